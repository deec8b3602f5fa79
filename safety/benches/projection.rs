//! Latency histogram of one projection tick at the full SPEC §5 size (14 variables, 126 rows, 16 dense collision
//! rows filled): both arms driven into each other and down towards the table, so nearly every tick is projected
//! with more candidates than rows. Prints p50/p90/p99/p99.9/max of `Projector::project` (row building, ranking,
//! the clarabel solve and the checks; the collision query is timed separately) and the iteration counts.
//! Figures go in BENCHMARKS.md (safety section).
//!
//! `cargo bench -p hvla-safety --bench projection` (`-- --ticks N` to change
//! the sample count, `-- --refinement STEPS` to override `projection.solver.iterative_refinement_max_iter`).

use std::hint::black_box;
use std::time::Instant;

#[path = "../tests/projection_sim/mod.rs"]
mod projection_sim;

use hvla_safety::collision::CollisionConfig;
use hvla_safety::projection::{ProjectionConfig, ProjectionInput, ProjectionOutput};
use nalgebra::Vector3;
use projection_sim::{DOWN_SEED, DT_S, N, RefGen, Sim, join, mirrored, percentile, pitched_down, resolved_rate};

struct Samples {
    name: &'static str,
    us: Vec<f64>,
    iterations: Vec<u32>,
    candidates: Vec<usize>,
}

impl Samples {
    fn new(name: &'static str) -> Self {
        Self { name, us: Vec::new(), iterations: Vec::new(), candidates: Vec::new() }
    }

    fn report(&mut self) {
        if self.us.is_empty() {
            println!("{:<34} no samples", self.name);
            return;
        }
        self.us.sort_by(f64::total_cmp);
        let mean = self.us.iter().sum::<f64>() / self.us.len() as f64;
        println!(
            "{:<34} n={:<6} p50 {:>7.1} µs  p90 {:>7.1}  p99 {:>7.1}  p99.9 {:>7.1}  max {:>7.1}  mean {:>7.1}",
            self.name,
            self.us.len(),
            percentile(&self.us, 50.0),
            percentile(&self.us, 90.0),
            percentile(&self.us, 99.0),
            percentile(&self.us, 99.9),
            self.us.last().copied().unwrap_or(f64::NAN),
            mean
        );
        if !self.iterations.is_empty() {
            let mut it = self.iterations.clone();
            it.sort_unstable();
            let mut c = self.candidates.clone();
            c.sort_unstable();
            println!(
                "{:<34} iterations p50 {} p99 {} max {}; candidates p50 {} max {}",
                "",
                it[it.len() / 2],
                it[(it.len() - 1) * 99 / 100],
                it[it.len() - 1],
                c[c.len() / 2],
                c[c.len() - 1]
            );
        }
    }
}

/// One timed tick: the query is done (and timed) outside `project`, as in the control loop.
fn timed_tick(sim: &mut Sim, q_ref: &[f64; N], out: &mut ProjectionOutput, query: &mut Samples) -> f64 {
    let frames = sim.frames(&sim.q);
    let t0 = Instant::now();
    sim.scene.query(&frames, &sim.stroke_m, &mut sim.normals, &mut sim.buffer);
    query.us.push(t0.elapsed().as_secs_f64() * 1e6);
    let input = ProjectionInput {
        dt_s: DT_S,
        q_sent_prev_rad: sim.q,
        qd_sent_prev_rad_s: sim.qd1,
        qd_sent_prev2_rad_s: sim.qd2,
        q_ref_rad: *q_ref,
        q_min_rad: sim.q_min,
        q_max_rad: sim.q_max,
        frames: &frames,
        candidates: sim.buffer.as_slice(),
        protective_stop: false,
    };
    let t0 = Instant::now();
    let r = sim.projector.project(black_box(&input), out);
    let us = t0.elapsed().as_secs_f64() * 1e6;
    r.expect("the benchmark scenario projects without failure");
    sim.qd2 = sim.qd1;
    sim.qd1 = out.qd_cmd_rad_s;
    sim.q = out.q_cmd_rad;
    us
}

fn main() {
    let mut ticks = 4000usize;
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--ticks") {
        ticks = args.get(i + 1).and_then(|s| s.parse().ok()).expect("--ticks N");
    }
    let mut config = ProjectionConfig::default();
    if let Some(i) = args.iter().position(|a| a == "--refinement") {
        config.solver.iterative_refinement_max_iter =
            args.get(i + 1).and_then(|s| s.parse().ok()).expect("--refinement STEPS");
    }
    println!("solver settings: {:?}", config.solver);
    let mut projected = Samples::new("project (projected ticks)");
    let mut resolved = Samples::new("project (re-solved ticks)");
    let mut bypass = Samples::new("project (bypass ticks)");
    let mut query = Samples::new("collision query (not in project)");
    let mut out = ProjectionOutput::default();

    // Scenario A: the arms reach across into each other, repeatedly (goal alternates every 1.5 s).
    let start = [0.0, 1.2, -1.0, 0.0, 0.0, 0.0];
    let q0 = join(&start, &mirrored(&start));
    let goals = [[-1.2, 1.2, -1.0, 0.0, 0.3, 0.0], [-0.9, 1.6, -1.3, 0.4, 0.8, 0.5], start];
    let mut sim = Sim::new(&config, CollisionConfig::default(), q0);
    let (kkt, ldl) = sim.projector.kkt_nonzeros();
    println!(
        "QP size: {} variables, {} rows, {} stored nonzeros in A; KKT {kkt} nonzeros, L {ldl}",
        sim.projector.variable_count(),
        sim.projector.row_count(),
        sim.projector.nonzero_count()
    );
    let mut rg = RefGen::new(q0);
    let mut t = 0usize;
    while projected.us.len() < ticks / 2 && t < 50 * ticks {
        let g = goals[(t / 300) % goals.len()];
        let goal = join(&g, &mirrored(&g));
        let q_ref = rg.next(&goal);
        let us = timed_tick(&mut sim, &q_ref, &mut out, &mut query);
        rg.sync(&out);
        // The first ticks warm caches and clarabel's lazily built internals; they are not samples.
        if t >= 50 {
            match (out.projected, out.solver.solves) {
                (false, _) => bypass.us.push(us),
                (true, 1) => {
                    projected.us.push(us);
                    projected.iterations.push(out.solver.iterations);
                    projected.candidates.push(out.candidate_count);
                }
                (true, _) => resolved.us.push(us),
            }
        }
        t += 1;
    }
    let counters_a = *sim.projector.counters();

    // Scenario B: both grippers, pitched 60° down, pushed down into the table at 0.3 m/s and lifted again,
    // alternating every second.
    let down = pitched_down(Vector3::new(0.35, 0.3, 0.2), 60f64.to_radians());
    let left = projection_sim::ik(&sim.model, &sim.cell.world_T_base[0], DOWN_SEED, &down);
    let right = mirrored(&left);
    let q0 = join(&left, &right);
    let mut sim = Sim::new(&config, CollisionConfig::default(), q0);
    let hold = [sim.frames(&q0)[0].world_T_tcp, sim.frames(&q0)[1].world_T_tcp];
    let mut goal_p = [hold[0].translation.vector, hold[1].translation.vector];
    let mut t = 0usize;
    let target = ticks - ticks / 2;
    while projected.us.len() < ticks / 2 + target && t < 50 * ticks {
        let frames = sim.frames(&sim.q);
        let v = if (t / 200) % 2 == 1 { 0.3 } else { -0.3 };
        for g in &mut goal_p {
            g.z = (g.z + v * DT_S).clamp(-0.1, 0.2);
        }
        let qd = resolved_rate(&frames, &[Vector3::new(0.0, 0.0, v); 2], &hold, &goal_p);
        let q_ref: [f64; N] = std::array::from_fn(|i| sim.q[i] + qd[i] * DT_S);
        let us = timed_tick(&mut sim, &q_ref, &mut out, &mut query);
        if t >= 50 {
            match (out.projected, out.solver.solves) {
                (false, _) => bypass.us.push(us),
                (true, 1) => {
                    projected.us.push(us);
                    projected.iterations.push(out.solver.iterations);
                    projected.candidates.push(out.candidate_count);
                }
                (true, _) => resolved.us.push(us),
            }
        }
        t += 1;
    }
    let counters_b = *sim.projector.counters();

    projected.report();
    resolved.report();
    bypass.report();
    query.report();
    println!("scenario A counters: {counters_a:?}");
    println!("scenario B counters: {counters_b:?}");
}
