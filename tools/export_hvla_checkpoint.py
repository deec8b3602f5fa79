#!/usr/bin/env python3
"""Export a CogACT / H-VLA checkpoint's two DiT heads into the safetensors layout `policy::hvla` loads.

    tools/.venv-export/bin/python tools/export_hvla_checkpoint.py CHECKPOINT [OUT.safetensors] \\
        [--contract model_contract.json] [--kam-prefix kam.] [--mpm-prefix mpm.] [--map SRC=DST ...]
    tools/.venv-export/bin/python tools/export_hvla_checkpoint.py --self-test

Input: a `.pt` (`torch.load(map_location="cpu", weights_only=True)`; torch is imported only for
this case and is not in tools/requirements-export.txt), or a state dict already flattened into a
`.safetensors` or `.npz` file (numpy only). Nested dicts are flattened with "." and CogACT's
`torch.save({"model": {...}})` wrapper is removed, so CogACT's DiT-B head reads as
`action_model.net.x_embedder.linear.weight` (`hvla-model.md` section 1.3). Without OUT the script
only reports.

Output: what `policy/src/hvla` reads (`heads.rs`, `dit.rs`, `weights.rs`), f32, C-contiguous:
    kam.net.*  mpm.net.*        the DiTs under CogACT's own names: x_embedder.linear,
                                t_embedder.mlp.{0,2}, z_embedder.linear, z_embedder.uncondition [1, C_u],
                                positional_embedding [T+1, H], blocks.N.attn.{qkv,proj},
                                blocks.N.mlp.{fc1,fc2}, final_layer.linear (PyTorch [out, in])
    {head}.encoders.{block}.{2i}.weight|bias    each conditioning MLP (nn.Sequential indices)
    {head}.encoders.{weights}.weight|bias       a wrist projector (one name for both views = shared)
hvla's DiT names are CogACT's with a head prefix, so the mapping is a prefix change: `--kam-prefix P`
sends every key `P<rest>` to `kam.<rest>` (likewise `--mpm-prefix`, and `--map SRC=DST` for anything
else, e.g. encoders stored elsewhere; the longest matching prefix wins; `none` skips a head). The
defaults, `kam.` and `mpm.`, are the best guess of `hvla-model.md` section 1.3 (one module group per
head, each an ActionModel with its DiT under `net.`); a single CogACT head is `--kam-prefix
action_model.` (or `ema_diffusion.` for its EMA weights: choose deliberately). Keys under no prefix
(the VLM: `projector`, `llm_backbone`, `vision_backbone`) are left out and counted. CogACT's unused
`net.history_embedder` is dropped. The shapes are checked, and with `--contract` the result is
compared with the contract's full tensor list (the same list `policy::hvla::weights::expected_tensors`
computes); on any difference nothing is written and every missing, unexpected and wrongly shaped
tensor is listed.

What the shapes settle (`hvla-model.md` section 6.5), printed for every head exported:
  - condition layout and width: `z_embedder.linear.weight` [H, C] gives C (4096 = CogACT's cognition
    alone; the paper implies 5120 for KAM, 7296 for MPM); `positional_embedding` [T+1, H] gives the
    token count, so one condition token means T+1 rows (KAM T = 1, MPM T = 16) (item 1);
  - `z_embedder.uncondition`: [1, 4096] (the first block) means CFG nulls only the cognition part and
    the other blocks stay; [1, C] means it nulls the whole condition (item 2, the section 1.3 trap);
  - action dim: `x_embedder.linear.weight` [H, A], 7 (CogACT, one arm) or 14 (H-VLA, two arms);
  - depth (block count), hidden H, mlp_ratio (fc1 rows / H), the matching preset (DiT-S/B/L) and so
    its head count (the one thing shapes cannot give: the contract names it);
  - the conditioning MLPs' widths and the wrist projector's input width: 2176 = DINOv2 + SigLIP patch
    features pooled before the projector, 4096 = after it; one projector tensor or one per view
    (part of item 4).
What a real checkpoint (its code and config, not its shapes) must still confirm:
  - the DINOv2 "CLS global feature": which layer, and whether normed (Prismatic strips CLS at
    layer 22) (item 3);
  - wrist pooling: mean or other, and before or after the projector if the width is ambiguous (item 4);
  - the activation inside the state, state+key and mask MLPs (an activation has no tensor); whether
    the state is normalized; whether the key-action fed to the MPM is normalized or absolute (item 5);
  - EMA or raw weights: which group a prefix names (item 6);
  - cfg_scale and DDIM steps used in H-VLA's evaluation (item 6; not in a state dict);
  - gripper dimensions (6, 13) and the normalization masks for the 14-D key-action and the deltas
    (item 7; `dataset_statistics.json`, not the weights).

`--self-test` (numpy only; also what makes the committed fixture): takes the reference script's
random state dict (`policy/tests/fixtures/hvla_heads/weights.safetensors`, written by
`tools/hvla_heads_reference.py`: CogACT key names under `kam.`/`mpm.`, history_embedder included),
nests it as a CogACT `{"model": {...}}` checkpoint with VLM and EMA groups beside the heads and some
tensors in f64 or Fortran order, exports it from `.npz` with the default prefixes and from
`.safetensors` with other ones against the fixture contract, checks the result is the reference
tensors bit for bit, checks a broken checkpoint is refused with every difference named, and writes
`policy/tests/fixtures/hvla_weights/exported_tiny.safetensors` (read by `policy/tests/hvla_weights.rs`
through the real load path). Deterministic: a rerun is byte-identical.
"""

import argparse
import json
import os
import re
import struct
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEADS_FIXTURES = os.path.join(ROOT, "policy", "tests", "fixtures", "hvla_heads")
EXPORT_FIXTURE = os.path.join(ROOT, "policy", "tests", "fixtures", "hvla_weights", "exported_tiny.safetensors")
GENERATOR = "tools/export_hvla_checkpoint.py"

# (contract name, hvla prefix, horizon T): policy/src/hvla/heads.rs HEAD_LAYOUT.
HEADS = (("key_action_model", "kam.", 1), ("motion_planning_model", "mpm.", 16))
FREQ_DIM = 256
UNUSED = ("history_embedder.",)  # under {head}net.: created and saved by CogACT, never used
COGNITION_WIDTH = 4096
PRESETS = {(6, 384): ("DiT-S", 4), (12, 768): ("DiT-B", 12), (24, 1024): ("DiT-L", 16)}


class ExportError(Exception):
    """A refusal with what to fix; the command line prints it and exits 2."""


# ---------------------------------------------------------------- safetensors, numpy only

ST_READ = {"F64": "<f8", "F32": "<f4", "F16": "<f2", "I64": "<i8", "I32": "<i4", "I16": "<i2", "I8": "i1", "U8": "u1", "BOOL": "?"}
ST_WRITE = {np.dtype("float32"): "F32"}


def read_safetensors(path):
    """name -> ndarray; BF16 (what many checkpoints hold) widened to f32 exactly (the top 16 bits)."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        if n > 100_000_000:
            raise ExportError(f"{path}: header length {n} is not safetensors")
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for name, e in header.items():
        if name == "__metadata__":
            continue
        begin, end = e["data_offsets"]
        raw = data[begin:end]
        if e["dtype"] == "BF16":
            a = (np.frombuffer(raw, dtype="<u2").astype(np.uint32) << 16).view(np.float32)
        elif e["dtype"] in ST_READ:
            a = np.frombuffer(raw, dtype=ST_READ[e["dtype"]])
        else:
            raise ExportError(f"{path}: tensor {name} has dtype {e['dtype']}, which this exporter does not read")
        out[name] = a.reshape(e["shape"])
    return out


def write_safetensors(path, tensors, metadata):
    """Sorted names, f32 little-endian, header padded to 8 bytes: a rerun is byte-identical."""
    header, blobs, offset = {}, [], 0
    for name in sorted(tensors):
        a = tensors[name]
        raw = np.ascontiguousarray(a, dtype="<f4").tobytes()
        header[name] = {"dtype": ST_WRITE[a.dtype], "shape": list(a.shape), "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    header["__metadata__"] = metadata
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for b in blobs:
            f.write(b)
    os.replace(tmp, path)  # never a half-written file under OUT's name


# ---------------------------------------------------------------- loading a checkpoint


def flatten(obj, prefix, out):
    if isinstance(obj, dict):
        for k, v in obj.items():
            flatten(v, f"{prefix}{k}.", out)
    else:
        out[prefix[:-1]] = obj
    return out


def torch_to_numpy(v):
    import torch  # only for .pt input

    if isinstance(v, torch.Tensor):
        v = v.detach().cpu()
        # numpy has no bf16: widen in torch (exact), like every float dtype to f32.
        return (v.to(torch.float32) if v.is_floating_point() else v).contiguous().numpy()
    return v


def load_checkpoint(path):
    """The checkpoint as a flat dict `dotted.name -> ndarray` (non-tensor entries kept as they are)."""
    ext = os.path.splitext(path)[1].lower()
    if ext in (".pt", ".pth", ".ckpt", ".bin"):
        try:
            import torch
        except ImportError:
            raise ExportError(f"{path} is a PyTorch file: install torch (tools/requirements-torch.txt) or export its state dict to .safetensors / .npz first")
        obj = torch.load(path, map_location="cpu", weights_only=True)
        flat = {k: torch_to_numpy(v) for k, v in flatten(obj, "", {}).items()}
    elif ext == ".safetensors":
        flat = read_safetensors(path)
    elif ext == ".npz":
        with np.load(path, allow_pickle=False) as z:
            flat = {k: z[k] for k in z.files}
    else:
        raise ExportError(f"{path}: expected a .pt, .safetensors or .npz checkpoint")
    # CogACT saves torch.save({"model": {...}}): drop that one wrapper so prefixes read as module groups.
    if flat and all(k.startswith("model.") for k in flat):
        flat = {k[len("model."):]: v for k, v in flat.items()}
    return flat


# ---------------------------------------------------------------- mapping to hvla's names


def build_maps(kam_prefix, mpm_prefix, extra):
    maps = []
    for src, dst in ((kam_prefix, "kam."), (mpm_prefix, "mpm.")):
        if src is not None and src.lower() != "none":
            maps.append((src, dst))
    for m in extra:
        if "=" not in m:
            raise ExportError(f"--map {m!r}: expected SRC=DST")
        maps.append(tuple(m.split("=", 1)))
    return sorted(maps, key=lambda m: -len(m[0]))


def is_unused(key):
    return any(key.startswith(f"{p}net.{u}") for _, p, _ in HEADS for u in UNUSED)


def map_tensors(flat, maps):
    """(tensors under hvla names as f32 C-contiguous, dropped history_embedder keys, left-out keys)."""
    out, sources, dropped, left_out = {}, {}, [], []
    for key in sorted(flat):
        match = next(((s, d) for s, d in maps if key.startswith(s)), None)
        if match is None:
            left_out.append(key)
            continue
        name = match[1] + key[len(match[0]):]
        if is_unused(name):
            dropped.append((key, list(np.shape(flat[key]))))
            continue
        a = flat[key]
        if not isinstance(a, np.ndarray) or a.dtype.kind != "f":
            raise ExportError(f"{key} -> {name}: a head tensor must be a float array, found {type(a).__name__} {getattr(a, 'dtype', '')}")
        if name in out:
            raise ExportError(f"{name} comes from both {sources[name]} and {key}: the prefixes overlap")
        out[name] = np.ascontiguousarray(a, dtype=np.float32)
        sources[name] = key
    return out, dropped, left_out


# ---------------------------------------------------------------- the contract's tensor list (policy::hvla::weights::expected_tensors)


def dit_tensors(prefix, hidden, depth, mlp_ratio, action_dim, horizon, cond, uncond):
    h, m = hidden, hidden * mlp_ratio
    out = []

    def linear(key, rows, cols):
        out.append((f"{prefix}{key}.weight", [rows, cols]))
        out.append((f"{prefix}{key}.bias", [rows]))

    linear("x_embedder.linear", h, action_dim)
    linear("t_embedder.mlp.0", h, FREQ_DIM)
    linear("t_embedder.mlp.2", h, h)
    linear("z_embedder.linear", h, cond)
    for i in range(depth):
        linear(f"blocks.{i}.attn.qkv", 3 * h, h)
        linear(f"blocks.{i}.attn.proj", h, h)
        linear(f"blocks.{i}.mlp.fc1", m, h)
        linear(f"blocks.{i}.mlp.fc2", h, m)
    linear("final_layer.linear", action_dim, h)
    out.append((f"{prefix}z_embedder.uncondition", [1, uncond]))
    out.append((f"{prefix}positional_embedding", [horizon + 1, h]))
    return out


def expected_tensors(contract):
    out = []
    for name, prefix, horizon in HEADS:
        spec = contract["heads"][name]
        dit = spec.get("dit")
        if dit is None:
            raise ExportError(f"contract: heads.{name}.dit is missing (hidden, depth, num_heads, mlp_ratio)")
        cond = sum(b["width"] for b in spec["condition"])
        out += dit_tensors(f"{prefix}net.", dit["hidden"], dit["depth"], dit["mlp_ratio"], contract["action_dim"], horizon, cond, spec["uncondition_shape"][1])
        seen = set()
        for b in spec["condition"]:
            enc = b.get("encoder")
            if enc is None:
                continue
            if enc["kind"] == "mlp":
                w = enc["widths"]
                for i in range(len(w) - 1):
                    out.append((f"{prefix}encoders.{b['name']}.{2 * i}.weight", [w[i + 1], w[i]]))
                    out.append((f"{prefix}encoders.{b['name']}.{2 * i}.bias", [w[i + 1]]))
            elif enc["weights"] not in seen:
                seen.add(enc["weights"])
                out.append((f"{prefix}encoders.{enc['weights']}.weight", [b["width"], enc["feature_width"]]))
                out.append((f"{prefix}encoders.{enc['weights']}.bias", [b["width"]]))
    return out


def compare(expected, tensors):
    found = {k: list(v.shape) for k, v in tensors.items()}
    missing, wrong = [], []
    for key, shape in expected:
        if key not in found:
            missing.append((key, shape))
        elif found.pop(key) != shape:
            wrong.append((key, shape, list(tensors[key].shape)))
    unexpected = sorted(found.items())
    return missing, unexpected, wrong


def check_dits_consistent(tensors):
    """Without a contract, each exported DiT must still be one CogACT DiT: its sizes are read from
    x_embedder, z_embedder, uncondition, positional_embedding, the blocks and fc1, and its `net.*`
    tensors must be exactly the list those sizes imply (a stray, missing or misshapen tensor is named)."""
    problems = []
    for _, prefix, _ in HEADS:
        p = f"{prefix}net."
        mine = {k: v for k, v in tensors.items() if k.startswith(p)}
        if not mine:
            continue
        try:
            h, a = mine[p + "x_embedder.linear.weight"].shape
            c = mine[p + "z_embedder.linear.weight"].shape[1]
            cu = mine[p + "z_embedder.uncondition"].shape[-1]
            t = mine[p + "positional_embedding"].shape[0] - 1
            ratio = mine[p + "blocks.0.mlp.fc1.weight"].shape[0] // h
        except (KeyError, ValueError, IndexError) as e:
            problems.append(f"{p}*: cannot read the DiT's sizes ({e!r} missing or malformed)")
            continue
        depth = len({m.group(1) for k in mine for m in [re.match(re.escape(p) + r"blocks\.(\d+)\.", k)] if m})
        missing, unexpected, wrong = compare(dit_tensors(p, h, depth, ratio, a, t, c, cu), mine)
        problems += [f"missing {k} {s}" for k, s in missing] + [f"unexpected {k} {s}" for k, s in unexpected]
        problems += [f"wrong shape {k}: {f}, the DiT's other tensors imply {e}" for k, e, f in wrong]
    if problems:
        raise ExportError("an exported DiT is not one CogACT DiT:\n  " + "\n  ".join(problems))


def mismatch_text(missing, unexpected, wrong):
    lines = [f"the exported tensors do not match the contract's tensor list: {len(missing)} missing, {len(unexpected)} unexpected, {len(wrong)} with another shape"]
    lines += [f"  missing     {k} {s}" for k, s in missing]
    lines += [f"  unexpected  {k} {s}" for k, s in unexpected]
    lines += [f"  wrong shape {k}: {f} in the checkpoint, the contract implies {e}" for k, e, f in wrong]
    lines.append("what to do: point --kam-prefix / --mpm-prefix / --map at the right module groups (see the candidates above), or fix the contract's heads.*.dit, condition widths and uncondition_shape to what the checkpoint says")
    return "\n".join(lines)


# ---------------------------------------------------------------- what the shapes say (hvla-model.md 6.5)


def dit_candidates(flat):
    """Prefixes in the checkpoint that hold a CogACT DiT, with their T (for choosing --kam/--mpm-prefix)."""
    out = []
    for key in sorted(flat):
        if key.endswith("net.x_embedder.linear.weight"):
            p = key[: -len("net.x_embedder.linear.weight")]
            pos = flat.get(p + "net.positional_embedding")
            out.append(f"  {p or '(top level)'!s:<32} T = {np.shape(pos)[0] - 1 if pos is not None else '?'}")
    return out


def head_report(tensors, name, prefix, horizon, spec):
    """Lines on one exported head: what its shapes settle, compared with the contract where given."""
    g = lambda k: tensors.get(f"{prefix}{k}")
    x = g("net.x_embedder.linear.weight")
    if x is None:
        return [f"{name} ({prefix}): nothing exported (no {prefix}net.x_embedder.linear.weight)"]
    h, a = x.shape
    lines = [f"{name} ({prefix}net.*)"]
    depth = len({m.group(1) for k in tensors for m in [re.match(re.escape(prefix) + r"net\.blocks\.(\d+)\.", k)] if m})
    fc1 = g("net.blocks.0.mlp.fc1.weight")
    ratio = fc1.shape[0] / h if fc1 is not None else None
    preset = PRESETS.get((depth, h))
    lines.append(f"  size: depth {depth}, hidden {h}, mlp_ratio {'?' if ratio is None else f'{ratio:g}'}" + (f" = {preset[0]} ({preset[1]} heads: the contract must say so, shapes cannot)" if preset else " (no CogACT preset: the contract must name num_heads)"))
    lines.append(f"  action dim {a}: " + {7: "CogACT's single-arm 7-D; the heads need 14 (two arms)", 14: "the two-arm 14-D interface"}.get(a, "neither 7 nor 14: the heads refuse it"))
    z = g("net.z_embedder.linear.weight")
    c = z.shape[1] if z is not None else None
    known = {COGNITION_WIDTH: "the cognition feature alone (CogACT)", 5120: "4096 + 1024 (cognition + state MLP, the KAM guess)", 7296: "4096 + 1024 + 2 x 512 + 128 + 1024 (the MPM guess)"}
    lines.append(f"  condition width C = {c} (z_embedder.linear.weight [H, C]): {known.get(c, 'a layout to read from the H-VLA code')}")
    u = g("net.z_embedder.uncondition")
    if u is not None:
        cu = u.shape[-1]
        if cu == c:
            what = "CFG nulls the whole condition"
        elif c is not None and cu < c:
            what = f"CFG nulls the first {cu} values only (the cognition block) and keeps the other blocks"
        else:
            what = "wider than the condition: the heads refuse it"
        lines.append(f"  uncondition {list(u.shape)}: {what}")
    pos = g("net.positional_embedding")
    if pos is not None:
        t = pos.shape[0] - 1
        note = "one condition token" if t == horizon else (f"expected T = {horizon} with one condition token: several condition tokens, or another horizon (the heads refuse it)")
        lines.append(f"  positional_embedding rows {pos.shape[0]} = T + 1 with T = {t}: {note}")
    enc = sorted(k for k in tensors if k.startswith(f"{prefix}encoders."))
    modules = {}
    for k in enc:
        mod = k[len(prefix + "encoders."):].rsplit(".", 1)[0]
        if k.endswith(".weight"):
            modules.setdefault(re.sub(r"\.\d+$", "", mod), []).append(tuple(tensors[k].shape))
    for mod, shapes in sorted(modules.items()):
        widths = [shapes[0][1]] + [s[0] for s in shapes]
        kind = "linear" if len(shapes) == 1 else "MLP"
        extra = ""
        if "wrist" in mod and len(shapes) == 1:
            fw = shapes[0][1]
            extra = {2176: " (input 2176: DINOv2 + SigLIP patches pooled before the projector)", 4096: " (input 4096: pooled after the Prismatic projector)"}.get(fw, "")
        lines.append(f"  encoder {mod}: {kind} widths {widths}{extra}")
    if not enc:
        lines.append(f"  no {prefix}encoders.* tensors: map the conditioning MLPs and wrist projector with --map SRC=DST")
    if spec is not None:
        first = spec["condition"][0]["width"] if spec["condition"] else None
        lines.append(f"  contract: C = {sum(b['width'] for b in spec['condition'])} (first block {first}), uncondition_shape {spec['uncondition_shape']}, dit {spec.get('dit')}")
    return lines


TO_CONFIRM = [
    "DINOv2 CLS feature: which layer, and whether normed (hvla-model.md 6.5 item 3)",
    "wrist pooling type (mean?) and placement where the width is ambiguous (item 4)",
    "activations inside the state, state+key and mask MLPs; state normalization; key-action fed to the MPM normalized or absolute (item 5)",
    "EMA or raw weights: which group the prefixes name (item 6)",
    "cfg_scale and DDIM steps of H-VLA's evaluation (item 6)",
    "gripper dimensions (6, 13) and the normalization masks of the key-action and the deltas (item 7)",
]


def report(flat, tensors, dropped, left_out, maps, contract):
    lines = ["prefixes: " + ", ".join(f"{s or '(top level)'} -> {d}" for s, d in maps)]
    groups = sorted({k.split(".", 1)[0] for k in flat})
    lines.append(f"checkpoint groups: {', '.join(groups)}")
    ema = [gname for gname in groups if "ema" in gname.lower()]
    if ema:
        lines.append(f"  EMA weights present under {', '.join(ema)}: the export took {', '.join(s for s, _ in maps)}; choose raw or EMA deliberately (6.5 item 6)")
    cands = dit_candidates(flat)
    if cands:
        lines.append("DiTs in the checkpoint (prefix, T from positional_embedding):")
        lines += cands
    left_groups = {}
    for k in left_out:
        left_groups[k.split(".", 1)[0]] = left_groups.get(k.split(".", 1)[0], 0) + 1
    if left_groups:
        lines.append("left out (under no prefix): " + ", ".join(f"{g} ({n})" for g, n in sorted(left_groups.items())))
    if dropped:
        lines.append("dropped (CogACT's unused history_embedder): " + ", ".join(f"{k} {s}" for k, s in dropped))
    for name, prefix, horizon in HEADS:
        lines += head_report(tensors, name, prefix, horizon, contract["heads"][name] if contract else None)
    lines.append("still to confirm against the H-VLA code (not in the shapes):")
    lines += [f"  - {t}" for t in TO_CONFIRM]
    return lines


# ---------------------------------------------------------------- the export


def export(checkpoint, out=None, contract_path=None, kam_prefix="kam.", mpm_prefix="mpm.", maps=(), quiet=False):
    """Returns the exported tensors; raises ExportError (nothing written) on any refusal."""
    flat = load_checkpoint(checkpoint)
    mp = build_maps(kam_prefix, mpm_prefix, maps)
    tensors, dropped, left_out = map_tensors(flat, mp)
    contract = None
    if contract_path:
        with open(contract_path) as f:
            contract = json.load(f)
    lines = report(flat, tensors, dropped, left_out, mp, contract)
    if not quiet:
        print("\n".join(lines))
    if not tensors:
        raise ExportError("no tensor is under the given prefixes; the DiTs listed above are the candidates for --kam-prefix / --mpm-prefix")
    if contract is None:
        check_dits_consistent(tensors)  # the contract's list, where given, is the stricter check
    else:
        missing, unexpected, wrong = compare(expected_tensors(contract), tensors)
        if missing or unexpected or wrong:
            raise ExportError(mismatch_text(missing, unexpected, wrong))
        if not quiet:
            print(f"contract {contract_path}: all {len(tensors)} tensors match")
    if contract is None and not quiet:
        print("no --contract: each DiT is self-consistent; the names and shapes were not compared with a contract (the heads will, at load)")
    if out:
        meta = {"generator": GENERATOR, "kam_prefix": str(kam_prefix), "mpm_prefix": str(mpm_prefix)}
        write_safetensors(out, tensors, meta)
        if not quiet:
            print(f"wrote {out} ({len(tensors)} tensors, {os.path.getsize(out)} bytes)")
    return tensors


# ---------------------------------------------------------------- self-test


def self_test():
    reference = read_safetensors(os.path.join(HEADS_FIXTURES, "weights.safetensors"))
    contract = os.path.join(HEADS_FIXTURES, "model_contract.json")
    rng = np.random.default_rng(15)
    assert any("history_embedder" in k for k in reference), "the reference state dict carries history_embedder"

    # The reference state dict as a CogACT checkpoint: {"model": {group: {...}}} with the VLM and an
    # EMA copy beside the heads, one tensor in f64 and one in Fortran order (what .float() and
    # .contiguous() fix in a real export).
    heads = {"kam": {}, "mpm": {}}
    for k, v in reference.items():
        group, rest = k.split(".", 1)
        heads[group][rest] = v
    heads["kam"]["net.t_embedder.mlp.0.weight"] = heads["kam"]["net.t_embedder.mlp.0.weight"].astype(np.float64)
    heads["mpm"]["net.blocks.0.mlp.fc1.weight"] = np.asfortranarray(heads["mpm"]["net.blocks.0.mlp.fc1.weight"])
    ckpt = {"model": {
        **heads,
        "projector": {"fc1.weight": rng.standard_normal((8, 6)).astype(np.float32)},
        "llm_backbone": {"llm.model.norm.weight": rng.standard_normal(8).astype(np.float32)},
        "ema_diffusion": {f"kam.{k}": rng.standard_normal(v.shape).astype(np.float32) for k, v in heads["kam"].items()},
    }}
    flat = flatten(ckpt, "", {})
    want = {k: v for k, v in reference.items() if "history_embedder" not in k}

    def same(got, label):
        assert sorted(got) == sorted(want), f"{label}: names {sorted(set(got) ^ set(want))}"
        for k in want:
            assert got[k].dtype == np.float32 and got[k].flags["C_CONTIGUOUS"], f"{label}: {k} f32 C-contiguous"
            assert got[k].shape == want[k].shape and got[k].tobytes() == want[k].tobytes(), f"{label}: {k} values"

    with tempfile.TemporaryDirectory() as tmp:
        npz = os.path.join(tmp, "cogact_style.npz")
        np.savez(npz, **flat)
        same(export(npz, EXPORT_FIXTURE, contract), "npz, default prefixes")
        same(read_safetensors(EXPORT_FIXTURE), "the written file")

        # Same heads under other group names, from .safetensors: the prefixes are what maps them.
        st = os.path.join(tmp, "renamed.safetensors")
        renamed = {re.sub(r"^model\.(kam|mpm)\.", lambda m: f"model.action_model.{'0' if m.group(1) == 'kam' else '1'}.", k): np.asarray(v, dtype=np.float32) for k, v in flat.items()}
        write_safetensors(st, renamed, {"generator": "self-test"})
        same(export(st, None, contract, "action_model.0.", "action_model.1.", quiet=True), "safetensors, custom prefixes")

        # A broken checkpoint: one key missing, one extra under a head, one wrong shape, all named; nothing written.
        broken = dict(flat)
        del broken["model.mpm.net.blocks.1.attn.proj.bias"]
        broken["model.kam.encoders.state_mlp.4.weight"] = np.zeros((16, 16), np.float32)
        broken["model.kam.net.z_embedder.uncondition"] = np.zeros((1, 64), np.float32)
        bad = os.path.join(tmp, "broken.npz")
        np.savez(bad, **broken)
        target = os.path.join(tmp, "never.safetensors")
        try:
            export(bad, target, contract, quiet=True)
            raise AssertionError("a broken checkpoint was exported")
        except ExportError as e:
            text = str(e)
        for needle in ("1 missing, 1 unexpected, 1 with another shape", "mpm.net.blocks.1.attn.proj.bias [32]", "kam.encoders.state_mlp.4.weight [16, 16]", "kam.net.z_embedder.uncondition: [1, 64] in the checkpoint, the contract implies [1, 48]"):
            assert needle in text, f"refusal names {needle!r}:\n{text}"
        assert not os.path.exists(target), "nothing written on refusal"
        # Without a contract, a DiT that is not one CogACT DiT is still refused.
        try:
            export(bad, target, None, quiet=True)
            raise AssertionError("an inconsistent DiT was exported")
        except ExportError as e:
            assert "missing mpm.net.blocks.1.attn.proj.bias [32]" in str(e), str(e)
        assert not os.path.exists(target), "nothing written on refusal"

    # The official reader agrees with ours on the committed file, where the package is installed.
    try:
        from safetensors.numpy import load_file
    except ImportError:
        print("safetensors package not installed: cross-read with the official reader skipped")
    else:
        same(load_file(EXPORT_FIXTURE), "safetensors.numpy.load_file")
    print("export_hvla_checkpoint self-test: PASS")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", help=".pt, .safetensors or .npz")
    p.add_argument("out", nargs="?", help="the .safetensors to write (omit to report only)")
    p.add_argument("--contract", help="model_contract.json to compare the export with (refuses on any difference)")
    p.add_argument("--kam-prefix", default="kam.", help="checkpoint prefix of the key-action model's module (its DiT under net.); 'none' to skip")
    p.add_argument("--mpm-prefix", default="mpm.", help="checkpoint prefix of the motion planning model's module; 'none' to skip")
    p.add_argument("--map", action="append", default=[], metavar="SRC=DST", help="another prefix mapping, e.g. cond.state_mlp.=kam.encoders.state_mlp.")
    p.add_argument("--self-test", action="store_true", help="export the reference state dict and write the committed fixture")
    args = p.parse_args()
    try:
        if args.self_test:
            self_test()
        elif not args.checkpoint:
            p.error("a checkpoint is needed (or --self-test)")
        else:
            export(args.checkpoint, args.out, args.contract, args.kam_prefix, args.mpm_prefix, args.map)
    except ExportError as e:
        sys.exit(f"export_hvla_checkpoint: {e}")


if __name__ == "__main__":
    main()
