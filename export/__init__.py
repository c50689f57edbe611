"""Checkpoint -> deployable policy (SPEC §11).

``python -m export CKPT --out DIR`` writes ``DIR/weights.npz`` (the Flax parameters, float32,
keyed by their '/'-joined path inside the ``params`` collection, e.g. ``gru_0/wi``) and
``DIR/policy.json`` (policy type, layer sizes, LiDAR geometry, frames, goal clip, action limits,
input normalisation, checkpoint step and config hash). ``export.runtime`` (numpy only) loads them.

This package's ``__init__`` imports nothing heavy: ``export.runtime`` must stay importable on a
robot without JAX. ``export_policy`` imports JAX/Flax lazily.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Mapping

from export.runtime import FORMAT, FORMAT_VERSION

__all__ = ["export_policy", "flatten_params", "config_hash"]

_LSTP_LAYERS = ("encoder", "attention", "hidden", "gru_layers", "heads", "state_features", "mlp",
                "action_dim")
_CNN_LAYERS = ("channels", "kernels", "strides", "dense", "action_dim")


def config_hash(config: Any) -> str:
    """A short stable hash of an environment config: sha256 of its sorted compact JSON, 16 hex
    digits (the same formula as ``lstp_jax.checkpoint.config_hash(config.to_dict())``)."""
    return hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def flatten_params(params: Mapping, convert: bool = True) -> dict:
    """{'a/b/kernel': np.float32 array} from a Flax params pytree (with or without the
    top-level ``params`` collection); ``convert=False`` keeps the leaves as they are."""
    import numpy as np

    if set(params) == {"params"}:
        params = params["params"]
    out: dict = {}

    def walk(prefix: str, node: Any) -> None:
        if hasattr(node, "items"):
            for k, v in node.items():
                walk(f"{prefix}/{k}" if prefix else str(k), v)
        else:
            out[prefix] = np.asarray(node, dtype=np.float32) if convert else node

    walk("", params)
    return out


def export_policy(policy_name: str, params: Any, env_config: Any, out_dir: str | Path,
                  meta: Mapping | None = None, net_kwargs: Mapping | None = None) -> Path:
    """Write ``weights.npz`` + ``policy.json`` for ``make_network(policy_name, **net_kwargs)``
    with ``params`` trained on ``env_config``; returns ``out_dir``.

    ``meta``: checkpoint metadata (``step``, ``config_hash``; missing ones are recorded as
    None / computed from ``env_config``). Raises ValueError on an unknown policy or on
    parameters that do not fit the network for the config's (frames, beams).
    """
    import jax
    import numpy as np

    from lstp_jax.cli import json_default
    from lstp_jax.metrics import strict_json
    from lstp_jax.networks import POLICIES, init_params, make_network

    if policy_name not in POLICIES:
        raise ValueError(f"unknown policy {policy_name!r}; allowed: {', '.join(POLICIES)}")
    meta = dict(meta or {})
    net_kwargs = dict(net_kwargs or {})
    lid = env_config.lidar
    net = make_network(policy_name, **net_kwargs)
    flat = flatten_params(params)
    want = flatten_params(jax.eval_shape(lambda: init_params(net, jax.random.key(0), lid.frames,
                                                            lid.beam_count)), convert=False)
    if set(flat) != set(want):
        raise ValueError(f"parameters do not match policy {policy_name!r}: missing "
                         f"{sorted(set(want) - set(flat))}, unexpected {sorted(set(flat) - set(want))}")
    bad = {k: (flat[k].shape, tuple(want[k].shape)) for k in want if flat[k].shape != tuple(want[k].shape)}
    if bad:
        raise ValueError(f"parameter shapes do not match policy {policy_name!r} for "
                         f"{lid.frames} frames x {lid.beam_count} beams: {bad} (got, expected)")
    for k, v in flat.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"parameter {k} has non-finite values")

    names = _CNN_LAYERS if policy_name == "cnn" else _LSTP_LAYERS
    layers = {n: getattr(net, n) for n in names}
    spec = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "policy": policy_name,
        "layers": layers,
        "lidar": {"beam_count": int(lid.beam_count), "fov": float(lid.fov), "max_range": float(lid.max_range),
                  "frames": int(lid.frames), "frame_stride": int(lid.frame_stride),
                  "stall_progress": float(lid.stall_progress),
                  "beam_angles": "beam i at -fov/2 + i*fov/(beam_count-1) from the heading, "
                                 "counter-clockwise (beam 0 on the right); frames oldest first, "
                                 "frame_stride control steps apart"},
        "goal_clip": float(lid.goal_clip),
        "action": {"v_max": float(env_config.robot.v_max), "w_max": float(env_config.robot.w_max),
                   "mapping": "v = v_max*(tanh(a0)+1)/2, w = w_max*tanh(a1); a = Gaussian mean"},
        "normalisation": {"max_range": float(net.max_range), "goal_distance": float(net.goal_clip),
                          "goal_heading": float(net.heading_scale), "v": float(net.v_max),
                          "w": float(net.w_max),
                          "range_encoding": str(net.range_encoding), "range_floor": float(net.range_floor),
                          "stall_input": bool(net.stall_input), "stall_scale": float(net.stall_scale),
                          "rule": "scans / max_range (range_encoding linear) or min(1, log(max(d, range_floor) / "
                                  "range_floor) / log(max_range / range_floor)) (log); "
                                  "[d, psi, v, w] / [goal_distance, goal_heading, v, w]; with stall_input a fifth "
                                  "entry min(1, stall / stall_scale), stall the seconds since the goal distance "
                                  "last fell lidar.stall_progress below its value at the last restart"},
        "inputs": {"frames": [int(lid.frames), int(lid.beam_count)], "goal": "[distance, heading]",
                   "vel": "[v, w] measured"},
        "control_dt": float(env_config.robot.dt),
        "step": meta.get("step"),
        "config_hash": meta.get("config_hash") or config_hash(env_config),
        "config_name": env_config.name,
        "train_config": env_config.to_dict(),
        "param_count": int(sum(v.size for v in flat.values())),
        "weights": {"file": "weights.npz", "dtype": "float32",
                    "shapes": {k: list(v.shape) for k, v in sorted(flat.items())}},
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "weights.npz", **flat)
    (out / "policy.json").write_text(json.dumps(strict_json(spec), indent=2, default=json_default) + "\n")
    return out
