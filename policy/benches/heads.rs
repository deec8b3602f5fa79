//! DiT-B heads on CPU: one query of KAM (T = 1, C = 5120) and MPM (T = 16, C = 7296) with DDIM-10 and CFG 1.5, batch 1, random weights; run by `tools/bench_heads.sh` beside the same heads in PyTorch.
//!
//! The condition embedding is part of each query (once per query, as the heads do); the
//! conditioning MLPs are not (neither side times them; they are < 0.03 GFLOP). Prints one JSON
//! line. `HVLA_BENCH_RUNS` (default 5) timed runs after one warm-up; `HVLA_BENCH_ENGINE=candle`
//! times the candle engine instead of the packed kernels (`cuda`: on GPU 0, with the feature). Our kernels run on the calling thread;
//! set `RAYON_NUM_THREADS=1` so candle (loading, the candle engine) uses one too.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{Device, Tensor};
use hvla_policy::contract::{ConditionBlock, HeadSpec};
use hvla_policy::hvla::weights::WeightMap;
use hvla_policy::hvla::{Engine, Head, Preset};

struct Lcg(u64);

impl Lcg {
    /// Uniform in [−scale, scale): weights need not be trained, only non-degenerate.
    fn fill(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n)
            .map(|_| {
                self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0) * scale
            })
            .collect()
    }
}

fn random_head(prefix: &str, spec: &HeadSpec, horizon: usize, rng: &mut Lcg) -> HashMap<String, Tensor> {
    let d = spec.dit.expect("preset");
    let (h, c) = (d.hidden, spec.condition_width());
    let mut shapes: Vec<(String, Vec<usize>)> = vec![
        ("x_embedder.linear.weight".into(), vec![h, 14]),
        ("x_embedder.linear.bias".into(), vec![h]),
        ("t_embedder.mlp.0.weight".into(), vec![h, 256]),
        ("t_embedder.mlp.0.bias".into(), vec![h]),
        ("t_embedder.mlp.2.weight".into(), vec![h, h]),
        ("t_embedder.mlp.2.bias".into(), vec![h]),
        ("z_embedder.linear.weight".into(), vec![h, c]),
        ("z_embedder.linear.bias".into(), vec![h]),
        ("z_embedder.uncondition".into(), vec![1, spec.uncondition_shape[1]]),
        ("positional_embedding".into(), vec![horizon + 1, h]),
        ("final_layer.linear.weight".into(), vec![14, h]),
        ("final_layer.linear.bias".into(), vec![14]),
    ];
    for i in 0..d.depth {
        for (name, out, inp) in
            [("attn.qkv", 3 * h, h), ("attn.proj", h, h), ("mlp.fc1", 4 * h, h), ("mlp.fc2", h, 4 * h)]
        {
            shapes.push((format!("blocks.{i}.{name}.weight"), vec![out, inp]));
            shapes.push((format!("blocks.{i}.{name}.bias"), vec![out]));
        }
    }
    shapes
        .into_iter()
        .map(|(k, shape)| {
            let n: usize = shape.iter().product();
            let fan_in = *shape.last().unwrap() as f32;
            let t = Tensor::from_vec(rng.fill(n, fan_in.powf(-0.5)), shape, &Device::Cpu).unwrap();
            (format!("{prefix}net.{k}"), t)
        })
        .collect()
}

fn spec(cond: [usize; 2]) -> HeadSpec {
    let block = |name: &str, width| ConditionBlock { name: name.into(), width, encoder: None };
    HeadSpec {
        ddim_steps: 10,
        cfg_scale: 1.5,
        // The DiT only sees the width; two pass-through blocks give C without the encoders.
        condition: vec![block("cognition", cond[0]), block("dino_cls", cond[1])],
        uncondition_shape: [1, 4096],
        dit: Some(Preset::DitB.spec()),
    }
}

fn main() {
    let runs: usize = std::env::var("HVLA_BENCH_RUNS").ok().and_then(|s| s.parse().ok()).unwrap_or(5);
    let engine = match std::env::var("HVLA_BENCH_ENGINE").as_deref() {
        Ok("candle") => Engine::Candle(Device::Cpu),
        Ok("cuda") => {
            Engine::Candle(Device::new_cuda(0).expect("HVLA_BENCH_ENGINE=cuda needs the cuda feature and GPU 0"))
        }
        _ => Engine::Cpu,
    };
    let mut rng = Lcg(0x5eed);
    let mut results = Vec::new();
    for (name, label, horizon, cond) in
        [("kam", "key_action_model", 1, [4096, 1024]), ("mpm", "motion_planning_model", 16, [4096, 3200])]
    {
        let s = spec(cond);
        let mut map = WeightMap::from_tensors(random_head(&format!("{name}."), &s, horizon, &mut rng));
        let head = Head::load(label, &s, horizon, &mut map, &format!("{name}."), engine.clone()).expect("head");
        drop(map);
        let z = rng.fill(s.condition_width(), 1.0);
        let noise = rng.fill(horizon * 14, 1.7);
        let mut times = Vec::new();
        for i in 0..=runs {
            let t0 = Instant::now();
            let out = head.sample(&z, &noise).expect("sample");
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            assert!(out.iter().all(|v| v.is_finite()));
            if i > 0 {
                times.push(ms);
            }
        }
        times.sort_by(f64::total_cmp);
        results.push(format!(
            "\"{name}\": {{\"min_ms\": {:.1}, \"median_ms\": {:.1}}}",
            times[0],
            times[times.len() / 2]
        ));
    }
    let engine_name = match &engine {
        Engine::Cpu => "packed",
        Engine::Candle(Device::Cpu) => "candle",
        Engine::Candle(_) => "candle-gpu",
    };
    println!(
        "{{\"engine\": \"{engine_name}\", \"threads\": 1, \"preset\": \"dit_b\", \"ddim_steps\": 10, \"cfg\": 1.5, \"runs\": {runs}, \"heads\": {{{}}}}}",
        results.join(", ")
    );
}
