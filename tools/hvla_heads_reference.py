#!/usr/bin/env python3
"""Reference H-VLA heads in PyTorch (CPU): parity fixtures for `policy::hvla`, and the PyTorch side of the heads benchmark.

The maths is a faithful rewrite of CogACT's action model (`hvla-model.md` section 1): the in-context
DiT (`action_model/models.py` with timm 0.9.10 `Attention`/`Mlp`), the squaredcos_cap_v2 schedule, the
"ddimN" respacing, `ddim_sample` with eta = 0 (f64 tables cast to f32 per step, epsilon re-derived
from x0 as upstream does), `forward_with_cfg`, the BOUNDS_Q99 un-normalization and the adaptive
ensembler. The H-VLA parts (the conditioning MLPs, the wrist projector, the condition layout) follow
the paper and the model contract, as the Rust side does; they are assumptions until a real
checkpoint is read (`hvla-model.md` section 6.5).

    fixtures:  tools/.venv-torch/bin/python tools/hvla_heads_reference.py fixtures
    benchmark: tools/.venv-torch/bin/python tools/hvla_heads_reference.py bench --threads 1

The fixtures are deterministic (fixed seeds, sorted keys); a rerun is byte-identical. Safetensors
files are written here by hand (the format is 8 bytes of header length, a JSON header, raw
little-endian data) so the only pinned package is torch (tools/requirements-torch.txt).
"""

import argparse
import json
import math
import os
import struct
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

PINNED_TORCH = "2.15.0"
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE_DIR = os.path.join(ROOT, "policy", "tests", "fixtures", "hvla_heads")
BASE_CONTRACT = os.path.join(ROOT, "policy", "tests", "fixtures", "model_contract.json")

TRAIN_STEPS = 100
FREQ_DIM = 256
LN_EPS = 1e-6


# ---------------------------------------------------------------- the DiT (CogACT models.py)


class TimestepEmbedder(nn.Module):
    def __init__(self, hidden):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(FREQ_DIM, hidden), nn.SiLU(), nn.Linear(hidden, hidden))

    @staticmethod
    def timestep_embedding(t, dim=FREQ_DIM, max_period=10000):
        # Cosines first (GLIDE), frequencies in f32, t as float: exactly DiT's code.
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(start=0, end=half, dtype=torch.float32) / half)
        args = t[:, None].float() * freqs[None]
        return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)

    def forward(self, t):
        return self.mlp(self.timestep_embedding(t).to(self.mlp[0].weight.dtype))


class LabelEmbedder(nn.Module):
    """Linear(C -> H) plus the learned null condition `uncondition` [1, C_u]."""

    def __init__(self, cond_dim, hidden, uncond_dim):
        super().__init__()
        self.linear = nn.Linear(cond_dim, hidden)
        self.uncondition = nn.Parameter(torch.randn(1, uncond_dim) * 0.5)

    def forward(self, z):
        return self.linear(z)


class Attention(nn.Module):
    """timm 0.9.10 Attention: fused qkv laid out (3, heads, head_dim), scale head_dim^-0.5, no mask."""

    def __init__(self, dim, num_heads):
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.scale = self.head_dim**-0.5
        self.qkv = nn.Linear(dim, dim * 3, bias=True)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k, v = qkv.unbind(0)
        x = F.scaled_dot_product_attention(q, k, v)
        x = x.transpose(1, 2).reshape(B, N, C)
        return self.proj(x)


class Mlp(nn.Module):
    def __init__(self, dim, hidden):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU(approximate="tanh")
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class DiTBlock(nn.Module):
    def __init__(self, hidden, num_heads, mlp_ratio):
        super().__init__()
        self.norm1 = nn.LayerNorm(hidden, elementwise_affine=False, eps=LN_EPS)
        self.attn = Attention(hidden, num_heads)
        self.norm2 = nn.LayerNorm(hidden, elementwise_affine=False, eps=LN_EPS)
        self.mlp = Mlp(hidden, hidden * mlp_ratio)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class FinalLayer(nn.Module):
    def __init__(self, hidden, out):
        super().__init__()
        self.norm_final = nn.LayerNorm(hidden, elementwise_affine=False, eps=LN_EPS)
        self.linear = nn.Linear(hidden, out)

    def forward(self, x):
        return self.linear(self.norm_final(x))


class DiT(nn.Module):
    def __init__(self, action_dim, horizon, cond_dim, uncond_dim, hidden, depth, num_heads, mlp_ratio=4):
        super().__init__()
        self.x_embedder = nn.Module()
        self.x_embedder.linear = nn.Linear(action_dim, hidden)
        self.history_embedder = nn.Module()  # stored in checkpoints, never used (past window 0)
        self.history_embedder.linear = nn.Linear(action_dim, hidden)
        self.t_embedder = TimestepEmbedder(hidden)
        self.z_embedder = LabelEmbedder(cond_dim, hidden, uncond_dim)
        self.positional_embedding = nn.Parameter(torch.randn(horizon + 1, hidden) * hidden**-0.5)
        self.blocks = nn.ModuleList([DiTBlock(hidden, num_heads, mlp_ratio) for _ in range(depth)])
        self.final_layer = FinalLayer(hidden, action_dim)

    def forward(self, x, t, z, trace=None):
        """x [B,T,A] noisy actions, t [B] original timestep values, z [B,1,C] conditions -> eps [B,T,A]."""
        x = self.x_embedder.linear(x)
        c = self.t_embedder(t).unsqueeze(1) + self.z_embedder(z)
        x = torch.cat((c, x), dim=1) + self.positional_embedding
        for block in self.blocks:
            x = block(x)
            if trace is not None:
                trace.append(x)
        return self.final_layer(x)[:, 1:, :]

    def forward_with_cfg(self, x, t, z, cfg_scale):
        """CogACT's forward_with_cfg: the first half of x twice against [cond; uncond]."""
        half = x[: len(x) // 2]
        combined = torch.cat([half, half], dim=0)
        eps = self.forward(combined, t, z)
        cond_eps, uncond_eps = torch.split(eps, len(eps) // 2, dim=0)
        half_eps = uncond_eps + cfg_scale * (cond_eps - uncond_eps)
        return torch.cat([half_eps, half_eps], dim=0)


# ---------------------------------------------------------------- schedule and DDIM (gaussian_diffusion.py, respace.py)


def cosine_betas(num_steps=TRAIN_STEPS, max_beta=0.999):
    def alpha_bar(s):
        return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

    return np.array(
        [min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta) for i in range(num_steps)],
        dtype=np.float64,
    )


def space_timesteps(num_steps, ddim_steps):
    if ddim_steps == 1:
        return [num_steps // 2]  # CogACT special-cases "ddim1" to {50}
    for stride in range(1, num_steps):
        if len(range(0, num_steps, stride)) == ddim_steps:
            return list(range(0, num_steps, stride))
    raise ValueError(f"cannot create exactly {ddim_steps} steps with an integer stride")


class Schedule:
    """GaussianDiffusion's f64 tables, optionally respaced (SpacedDiffusion)."""

    def __init__(self, betas):
        self.betas = betas
        alphas = 1.0 - betas
        self.alphas_cumprod = np.cumprod(alphas, axis=0)
        self.alphas_cumprod_prev = np.append(1.0, self.alphas_cumprod[:-1])
        self.sqrt_recip_alphas_cumprod = np.sqrt(1.0 / self.alphas_cumprod)
        self.sqrt_recipm1_alphas_cumprod = np.sqrt(1.0 / self.alphas_cumprod - 1)

    @staticmethod
    def spaced(base_betas, use_timesteps):
        base = Schedule(base_betas)
        last, new_betas, timestep_map = 1.0, [], []
        for i, ac in enumerate(base.alphas_cumprod):
            if i in use_timesteps:
                new_betas.append(1 - ac / last)
                last = ac
                timestep_map.append(i)
        s = Schedule(np.array(new_betas, dtype=np.float64))
        s.timestep_map = timestep_map
        return s


def extract(arr, k, shape):
    # _extract_into_tensor: the f64 table indexed, then .float(), then broadcast.
    return torch.from_numpy(arr)[torch.tensor([k])].float().reshape(1, 1, 1) + torch.zeros(shape)


def ddim_sample(model, noise, z, sched, cfg_scale=None):
    """ddim_sample_loop with eta = 0, clip_denoised = False. With cfg, z is [cond; uncond] and noise is
    the single trajectory; CogACT doubles it ([n; n]) and keeps the first half, which is the same."""
    x = torch.cat([noise, noise], 0) if cfg_scale is not None else noise
    for k in reversed(range(len(sched.timestep_map))):
        t = torch.tensor([sched.timestep_map[k]] * x.shape[0])
        eps_hat = model.forward_with_cfg(x, t, z, cfg_scale) if cfg_scale is not None else model.forward(x, t, z)
        x0 = extract(sched.sqrt_recip_alphas_cumprod, k, x.shape) * x - extract(sched.sqrt_recipm1_alphas_cumprod, k, x.shape) * eps_hat
        eps = (extract(sched.sqrt_recip_alphas_cumprod, k, x.shape) * x - x0) / extract(sched.sqrt_recipm1_alphas_cumprod, k, x.shape)
        alpha_bar = extract(sched.alphas_cumprod, k, x.shape)
        alpha_bar_prev = extract(sched.alphas_cumprod_prev, k, x.shape)
        sigma = 0.0 * torch.sqrt((1 - alpha_bar_prev) / (1 - alpha_bar)) * torch.sqrt(1 - alpha_bar / alpha_bar_prev)
        x = x0 * torch.sqrt(alpha_bar_prev) + torch.sqrt(1 - alpha_bar_prev - sigma**2) * eps
    return x[: noise.shape[0]]


# ---------------------------------------------------------------- H-VLA conditioning (paper, model contract)

ACTIVATIONS = {"silu": nn.SiLU, "gelu": nn.GELU, "gelu_tanh": lambda: nn.GELU(approximate="tanh"), "relu": nn.ReLU}


def make_mlp(widths, activation):
    layers = []
    for i in range(len(widths) - 1):
        layers.append(nn.Linear(widths[i], widths[i + 1]))
        if i + 2 < len(widths):
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class Head(nn.Module):
    """One head: the DiT under `net`, plus the encoders its condition blocks name."""

    def __init__(self, spec, dit, horizon, action_dim=14):
        super().__init__()
        self.spec = spec
        cond = sum(b["width"] for b in spec["condition"])
        self.net = DiT(action_dim, horizon, cond, spec["uncondition_shape"][1], dit["hidden"], dit["depth"], dit["num_heads"], dit["mlp_ratio"])
        self.encoders = nn.ModuleDict()
        for b in spec["condition"]:
            enc = b.get("encoder")
            if enc is None:
                continue
            if enc["kind"] == "mlp":
                self.encoders[b["name"]] = make_mlp(enc["widths"], enc["activation"])
            elif enc["weights"] not in self.encoders:
                self.encoders[enc["weights"]] = nn.Linear(enc["feature_width"], b["width"])

    def condition(self, inputs):
        """The condition vector [1, C] from the raw inputs (f32), in the contract's block order."""
        parts = []
        for b in self.spec["condition"]:
            name, enc = b["name"], b.get("encoder")
            if enc is None:
                parts.append(inputs[name])
            elif enc["kind"] == "mlp":
                src = {"state_mlp": "state", "state_key_action_mlp": "state_key_action", "wrist_mask_mlp": "wrist_mask"}[name]
                parts.append(self.encoders[name](inputs[src]))
            else:
                view = {"wrist_left": 0, "wrist_right": 1}[name]
                patches = inputs["wrist_patches"][view]  # [P, F], zero-filled when missing
                pooled = patches.mean(dim=0, keepdim=True)
                parts.append(self.encoders[enc["weights"]](pooled) * inputs["wrist_mask"][:, view : view + 1])
        return torch.cat(parts, dim=-1)

    def uncondition(self, z):
        """The null condition: the learned vector replaces the first block or the whole condition."""
        u = self.net.z_embedder.uncondition
        return u if u.shape[1] == z.shape[1] else torch.cat([u, z[:, u.shape[1] :]], dim=-1)


# ---------------------------------------------------------------- normalization and the ensembler (CogACT)


def normalize(stats, x):
    q01, q99, mask = np.array(stats["q01"]), np.array(stats["q99"]), np.array(stats["mask"])
    return np.where(mask, np.clip(2 * (x - q01) / (q99 - q01 + 1e-8) - 1, -1, 1), x)


def unnormalize(stats, x_n, grippers=(6, 13), threshold=0.5):
    q01, q99, mask = np.array(stats["q01"]), np.array(stats["q99"]), np.array(stats["mask"])
    x = np.clip(x_n, -1, 1)
    for g in grippers:
        x[..., g] = np.where(x[..., g] < threshold, 0, 1)
    return np.where(mask, 0.5 * (x + 1) * (q99 - q01) + q01, x)


def ensemble_trace(chunks, horizon, alpha):
    history, out = [], []
    for chunk in chunks:
        history.append(chunk)
        history = history[-horizon:]
        n = len(history)
        preds = np.stack([pred[i] for i, pred in zip(range(n - 1, -1, -1), history)])
        ref = preds[n - 1, :]
        cos = np.sum(preds * ref, axis=1) / (np.linalg.norm(preds, axis=1) * np.linalg.norm(ref) + 1e-7)
        w = np.exp(alpha * cos)
        w = w / w.sum()
        out.append(np.sum(w[:, None] * preds, axis=0))
    return np.stack(out)


# ---------------------------------------------------------------- safetensors, by hand

DTYPES = {np.dtype("float32"): "F32", np.dtype("float64"): "F64", np.dtype("int64"): "I64"}


def save_safetensors(path, tensors, metadata=None):
    header, blobs, offset = {}, [], 0
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name])
        raw = a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
        header[name] = {"dtype": DTYPES[a.dtype], "shape": list(a.shape), "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    if metadata:
        header["__metadata__"] = metadata
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for b in blobs:
            f.write(b)


def np32(t):
    return t.detach().contiguous().numpy().astype(np.float32)


# ---------------------------------------------------------------- the tiny fixture model

TINY_DIT = {"hidden": 32, "depth": 2, "num_heads": 4, "mlp_ratio": 4}
TINY = {
    # The same block names and encoder kinds as a full-size checkpoint, with tiny widths.
    "key_action_model": {
        "ddim_steps": 10,
        "cfg_scale": 1.5,
        "dit": TINY_DIT,
        "condition": [
            {"name": "cognition", "width": 48},
            {"name": "state_mlp", "width": 16, "encoder": {"kind": "mlp", "widths": [14, 32, 16], "activation": "silu"}},
        ],
        "uncondition_shape": [1, 48],
    },
    "motion_planning_model": {
        "ddim_steps": 10,
        "cfg_scale": 1.5,
        "dit": TINY_DIT,
        "condition": [
            {"name": "cognition", "width": 48},
            {"name": "dino_cls", "width": 24},
            {"name": "wrist_left", "width": 16, "encoder": {"kind": "wrist_projector", "feature_width": 40, "weights": "wrist_projector"}},
            {"name": "wrist_right", "width": 16, "encoder": {"kind": "wrist_projector", "feature_width": 40, "weights": "wrist_projector"}},
            {"name": "wrist_mask_mlp", "width": 8, "encoder": {"kind": "mlp", "widths": [2, 8, 8], "activation": "gelu"}},
            {"name": "state_key_action_mlp", "width": 16, "encoder": {"kind": "mlp", "widths": [28, 32, 16], "activation": "gelu_tanh"}},
        ],
        "uncondition_shape": [1, 128],
    },
}
WRIST_PATCHES = 6


def build_tiny():
    torch.manual_seed(20261213)
    kam = Head(TINY["key_action_model"], TINY_DIT, horizon=1)
    mpm = Head(TINY["motion_planning_model"], TINY_DIT, horizon=16)
    for head in (kam, mpm):
        # Nothing zero: the real final layer is zero-initialised, which would hide every error.
        for name, p in head.named_parameters():
            if name.endswith("bias"):
                with torch.no_grad():
                    p.uniform_(-0.2, 0.2)
    return kam, mpm


def head_weights(prefix, head):
    return {f"{prefix}.{k}": np32(v) for k, v in head.state_dict().items()}


def write_fixtures(out_dir):
    os.makedirs(out_dir, exist_ok=True)
    kam, mpm = build_tiny()
    weights = {**head_weights("kam", kam), **head_weights("mpm", mpm)}
    save_safetensors(os.path.join(out_dir, "weights.safetensors"), weights, {"generator": "tools/hvla_heads_reference.py", "torch": torch.__version__})

    with open(BASE_CONTRACT) as f:
        contract = json.load(f)
    contract["model"] = "hvla tiny parity fixture (random weights, tools/hvla_heads_reference.py)"
    contract["heads"] = TINY
    for key in ("heads.key_action_model.dit", "heads.motion_planning_model.dit"):
        contract["assumptions"].append(key)
    with open(os.path.join(out_dir, "model_contract.json"), "w") as f:
        json.dump(contract, f, indent=2)
        f.write("\n")

    cases = {}
    g = torch.Generator().manual_seed(7)
    rand = lambda *s: torch.randn(*s, generator=g)

    # Schedule tables (f64) and respacings.
    betas = cosine_betas()
    base = Schedule(betas)
    cases["schedule.betas"] = betas
    cases["schedule.alphas_cumprod"] = base.alphas_cumprod
    for n in (10, 5, 1):
        s = Schedule.spaced(betas, set(space_timesteps(TRAIN_STEPS, n)))
        cases[f"schedule.ddim{n}.timesteps"] = np.array(s.timestep_map, dtype=np.int64)
        cases[f"schedule.ddim{n}.alphas_cumprod"] = s.alphas_cumprod
        cases[f"schedule.ddim{n}.alphas_cumprod_prev"] = s.alphas_cumprod_prev
        cases[f"schedule.ddim{n}.sqrt_recip_alphas_cumprod"] = s.sqrt_recip_alphas_cumprod
        cases[f"schedule.ddim{n}.sqrt_recipm1_alphas_cumprod"] = s.sqrt_recipm1_alphas_cumprod

    # Timestep embedding: the raw sinusoid (shared) and each head's t_embedder.
    t = torch.tensor([0.0, 1.0, 10.0, 50.0, 90.0, 99.0])
    cases["t_embedding.t"] = np32(t)
    cases["t_embedding.sinusoid"] = np32(TimestepEmbedder.timestep_embedding(t))

    with torch.no_grad():
        for prefix, head, horizon in (("kam", kam, 1), ("mpm", mpm, 16)):
            net = head.net
            cond = sum(b["width"] for b in head.spec["condition"])
            cases[f"{prefix}.t_embedding"] = np32(net.t_embedder(t))
            # One forward at batch 2 with two different timesteps, with the block outputs.
            x = rand(2, horizon, 14)
            z = rand(2, 1, cond)
            tt = torch.tensor([90, 30])
            trace = []
            eps = net.forward(x, tt, z, trace=trace)
            cases.update({f"{prefix}.forward.x": np32(x), f"{prefix}.forward.t": tt.numpy().astype(np.int64), f"{prefix}.forward.z": np32(z[:, 0])})
            cases[f"{prefix}.forward.z_emb"] = np32(net.z_embedder(z)[:, 0])
            cases[f"{prefix}.forward.block0"] = np32(trace[0])
            cases[f"{prefix}.forward.eps"] = np32(eps)
            # CFG forward at 1.5 with the learned null condition.
            zc = rand(1, cond)
            zu = head.uncondition(zc)
            x1 = rand(1, horizon, 14)
            t1 = torch.tensor([60, 60])
            eps_cfg = net.forward_with_cfg(torch.cat([x1, x1]), t1, torch.cat([zc, zu])[:, None, :], 1.5)[:1]
            cases.update({f"{prefix}.cfg.x": np32(x1), f"{prefix}.cfg.z": np32(zc), f"{prefix}.cfg.t": np.array([60], dtype=np.int64), f"{prefix}.cfg.eps": np32(eps_cfg)})
            # DDIM-10 (CFG 1.5) and DDIM-5 (CFG 1.5 and without CFG) with fixed noise.
            noise = rand(1, horizon, 14)
            cases[f"{prefix}.ddim.noise"] = np32(noise)
            cases[f"{prefix}.ddim.z"] = np32(zc)
            z2 = torch.cat([zc, zu])[:, None, :]
            for n in (10, 5):
                s = Schedule.spaced(betas, set(space_timesteps(TRAIN_STEPS, n)))
                cases[f"{prefix}.ddim{n}.cfg1.5"] = np32(ddim_sample(net, noise, z2, s, 1.5))
            s5 = Schedule.spaced(betas, set(space_timesteps(TRAIN_STEPS, 5)))
            cases[f"{prefix}.ddim5.nocfg"] = np32(ddim_sample(net, noise, zc[:, None, :], s5, None))

        # The whole two-stage query (conditioning MLPs, wrist pooling with a missing view, KAM,
        # key-action round trip through the statistics, MPM, un-normalization).
        norm = contract["normalization"]
        rng = np.random.default_rng(11)
        widths = {b["name"]: b["width"] for b in TINY["motion_planning_model"]["condition"]}
        state = np.array(norm["state"]["q01"]) + rng.uniform(0.1, 0.9, 14) * (np.array(norm["state"]["q99"]) - np.array(norm["state"]["q01"]))
        state[[6, 13]] = [1.0, 0.0]
        cog = rand(1, widths["cognition"])
        cls = rand(1, widths["dino_cls"])
        patches = rand(2, WRIST_PATCHES, 40)
        patches[1] = 0.0  # the right wrist camera is missing: zero-filled, mask bit 0
        mask = torch.tensor([[1.0, 0.0]])
        noise_k = rand(1, 1, 14)
        noise_a = rand(1, 16, 14)
        state_n = torch.from_numpy(normalize(norm["state"], state)).float()[None]
        s10 = Schedule.spaced(betas, set(space_timesteps(TRAIN_STEPS, 10)))
        zk = kam.condition({"cognition": cog, "state": state_n})
        key_n = ddim_sample(kam.net, noise_k, torch.cat([zk, kam.uncondition(zk)])[:, None, :], s10, 1.5)
        key_abs = unnormalize(norm["key_action"], key_n[0, 0].double().numpy().copy())
        key_cond_n = torch.from_numpy(normalize(norm["key_action"], key_abs)).float()[None]
        inputs = {"cognition": cog, "dino_cls": cls, "wrist_patches": patches, "wrist_mask": mask, "state_key_action": torch.cat([state_n, key_cond_n], -1)}
        za = mpm.condition(inputs)
        chunk_n = ddim_sample(mpm.net, noise_a, torch.cat([za, mpm.uncondition(za)])[:, None, :], s10, 1.5)
        chunk = unnormalize(norm["action"], chunk_n[0].double().numpy().copy())
        for g_idx in (6, 13):
            margin = min(abs(float(key_n[0, 0, g_idx]) - 0.5), float((chunk_n[0, :, g_idx] - 0.5).abs().min()))
            if margin < 1e-3:
                sys.exit(f"gripper output within {margin} of the threshold: change a seed so parity is not decided by rounding")
        cases.update({
            "query.state": state,
            "query.cognition": np32(cog[0]),
            "query.dino_cls": np32(cls[0]),
            "query.wrist_patches": np32(patches),
            "query.wrist_mask": np32(mask[0]),
            "query.noise_key": np32(noise_k[0]),
            "query.noise_chunk": np32(noise_a[0]),
            "query.kam_condition": np32(zk[0]),
            "query.key_action_normalized": np32(key_n[0, 0]),
            "query.key_action": key_abs,
            "query.mpm_condition": np32(za[0]),
            "query.chunk_normalized": np32(chunk_n[0]),
            "query.chunk": chunk,
        })

    # Un-normalization of a random [16, 14] array (f64), values beyond [-1, 1] included.
    xn = rng.uniform(-1.3, 1.3, (16, 14))
    cases["unnormalize.input"] = xn
    cases["unnormalize.output"] = unnormalize(norm["action"], xn.copy())

    # Ensembler traces over 10 synthetic chunks (a drifting trajectory plus noise), K = 2 and 7.
    base_chunk = np.cumsum(rng.normal(0, 0.3, (25, 14)), axis=0)
    chunks = np.stack([base_chunk[i : i + 16] + rng.normal(0, 0.2, (16, 14)) for i in range(10)])
    cases["ensemble.chunks"] = chunks
    for k in (2, 7):
        cases[f"ensemble.k{k}_alpha0.1"] = ensemble_trace(chunks, k, 0.1)

    save_safetensors(os.path.join(out_dir, "cases.safetensors"), cases, {"generator": "tools/hvla_heads_reference.py", "torch": torch.__version__})
    total = sum(os.path.getsize(os.path.join(out_dir, f)) for f in os.listdir(out_dir))
    print(f"wrote {out_dir} ({total} bytes)")


# ---------------------------------------------------------------- benchmark


PRESETS = {"dit_s": (6, 384, 4), "dit_b": (12, 768, 12), "dit_l": (24, 1024, 16)}


def bench(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    depth, hidden, heads = PRESETS[args.preset]
    betas = cosine_betas()
    sched = Schedule.spaced(betas, set(space_timesteps(TRAIN_STEPS, args.steps)))
    results = {}
    for name, horizon, cond in (("kam", 1, 5120), ("mpm", 16, 7296)):
        net = DiT(14, horizon, cond, 4096, hidden, depth, heads).eval()
        zc = torch.randn(1, cond)
        zu = torch.cat([net.z_embedder.uncondition, zc[:, 4096:]], -1)
        z2 = torch.cat([zc, zu])[:, None, :]
        noise = torch.randn(1, horizon, 14)
        times = []
        with torch.inference_mode():
            for i in range(args.warmup + args.runs):
                t0 = time.perf_counter()
                ddim_sample(net, noise, z2, sched, args.cfg)
                if i >= args.warmup:
                    times.append((time.perf_counter() - t0) * 1e3)
        results[name] = {"min_ms": min(times), "median_ms": float(np.median(times))}
    print(json.dumps({"torch": torch.__version__, "threads": torch.get_num_threads(), "preset": args.preset, "ddim_steps": args.steps, "cfg": args.cfg, "runs": args.runs, "heads": results}))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fixtures", help="write the parity fixtures")
    f.add_argument("--out", default=FIXTURE_DIR)
    b = sub.add_parser("bench", help="time the DiT heads (DDIM, CFG, batch 1) in PyTorch eager")
    b.add_argument("--threads", type=int, default=1)
    b.add_argument("--preset", default="dit_b", choices=sorted(PRESETS))
    b.add_argument("--steps", type=int, default=10)
    b.add_argument("--cfg", type=float, default=1.5)
    b.add_argument("--runs", type=int, default=5)
    b.add_argument("--warmup", type=int, default=1)
    args = p.parse_args()
    if torch.__version__.split("+")[0] != PINNED_TORCH:
        sys.exit(f"torch {torch.__version__} found; the fixtures are made with torch=={PINNED_TORCH} (tools/requirements-torch.txt)")
    write_fixtures(args.out) if args.cmd == "fixtures" else bench(args)


if __name__ == "__main__":
    main()
