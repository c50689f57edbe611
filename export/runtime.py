"""Numpy-only deployment runtime of an exported LSTP-Nav policy (SPEC §11).

This module imports numpy and the standard library only: copy it (with ``weights.npz`` and
``policy.json`` written by ``python -m export``) to a robot and run it without JAX/Flax/torch.

::

    from export.runtime import Policy, Navigator, scan_to_frame
    policy = Policy.load("exported/", v_limit=0.22, w_limit=2.84)   # TurtleBot3 limits
    nav = Navigator(policy)
    v, w = nav.step_scan(msg.ranges, msg.angle_min, msg.angle_increment,
                         msg.range_min, msg.range_max,
                         pose=(x, y, yaw), goal=(gx, gy), vel=(v_meas, w_meas))

``Policy.act(frames, goal, vel)`` is deterministic: the Gaussian mean of the policy mapped through
``v = v_max (tanh(a0) + 1) / 2``, ``w = w_max tanh(a1)`` (SPEC §2), batched
((B, F, N), (B, 2), (B, 2)) -> ((B,), (B,)) or single ((F, N), (2,), (2,)) -> (float, float).
It re-implements the four Flax networks of ``lstp_jax.networks`` in float32 numpy and matches
them to <= 1e-5 (tested). The implementation is algebraically re-arranged for speed, not
structurally identical:

* the input normalisation (scan / max_range, state / [goal_clip, pi, v_max, w_max]) is folded
  into the first layer's weights (a policy trained with ``range_encoding: log`` has its ranges
  encoded first, as ``lstp_jax.networks.encode_ranges`` does);
* GRU: the three gates' kernels are concatenated (one input projection for all frames at once,
  one (H, 3H) recurrent product per step), and the first step (h_0 = 0) skips the recurrent
  product; equations are those of ``flax.linen.GRUCell``;
* attention (one query, the last frame): instead of projecting every frame to keys and values,
  the query is pulled back through each head's key kernel (logits = H_f . (W_k,h q_h); the key
  bias adds the same constant to every logit of a head and cancels in the softmax) and the
  attention weights average the frames *before* the value kernel
  (sum_f p_f (H_f W_v + b_v) = (sum_f p_f H_f) W_v + b_v since sum_f p_f = 1);
  the query is scaled by 1/sqrt(head_dim) as in ``flax.linen.dot_product_attention``;
* linear chains are multiplied out: attention output kernel x actor's first layer (top half),
  state residual kernel x actor's first layer (bottom half);
* the critic is not evaluated (``act`` needs only the actor mean).

Platform limits: ``Policy.load(DIR, v_limit=..., w_limit=...)`` scales the commands from the
trained limits (``v_max``, ``w_max`` of ``policy.json``) proportionally,
``v_out = v * v_limit / v_max``, ``w_out = w * w_limit / w_max``, and maps the *measured*
velocity passed to ``act`` back into trained units by the inverse factors (so the policy sees
the speed it commanded, not the platform's slower one). Without limits the trained ones apply.
"""
from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["Policy", "Navigator", "scan_to_frame", "clean_ranges", "goal_features", "wrap_angle", "FORMAT"]

FORMAT = "lstp-jax-policy"
FORMAT_VERSION = 1


# ------------------------------------------------------------------------------------------
# elementwise helpers (float32 in, float32 out; no overflow warnings)
# ------------------------------------------------------------------------------------------
def _elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, np.float32(0.0))))


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, np.float32(0.0), out=x)


def wrap_angle(a):
    """Wrap angle(s) to (-pi, pi]."""
    return math.pi - np.mod(math.pi - np.asarray(a, np.float64), 2.0 * math.pi)


# ------------------------------------------------------------------------------------------
# the policy
# ------------------------------------------------------------------------------------------
class Policy:
    """An exported policy: ``Policy.load(DIR)``, then ``act(frames, goal, vel) -> (v, w)``."""

    def __init__(self, spec: dict, weights: dict[str, np.ndarray], v_limit: float | None = None,
                 w_limit: float | None = None):
        if spec.get("format") != FORMAT:
            raise ValueError(f"not an exported lstp-jax policy (format {spec.get('format')!r})")
        if int(spec.get("format_version", 0)) > FORMAT_VERSION:
            raise ValueError(f"policy format version {spec['format_version']} is newer than this "
                             f"runtime ({FORMAT_VERSION})")
        self.spec = spec
        self.policy = spec["policy"]
        lid = spec["lidar"]
        self.frames = int(lid["frames"])
        self.frame_stride = int(lid.get("frame_stride", 1))  # control steps between stacked frames (older exports: 1)
        if self.frames < 1 or self.frame_stride < 1:
            raise ValueError(f"policy.json: lidar.frames = {self.frames} and lidar.frame_stride = "
                             f"{self.frame_stride} must be integers >= 1")
        self.beams = int(lid["beam_count"])
        self.fov = float(lid["fov"])
        self.max_range = float(lid["max_range"])
        self.goal_clip = float(spec["goal_clip"])
        self.v_max = float(spec["action"]["v_max"])
        self.w_max = float(spec["action"]["w_max"])
        for name, v in (("lidar.max_range", self.max_range), ("lidar.fov", self.fov), ("goal_clip", self.goal_clip),
                        ("action.v_max", self.v_max), ("action.w_max", self.w_max)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"policy.json: {name} = {v} must be a finite number > 0")
        self.v_limit = self.v_max if v_limit is None else float(v_limit)
        self.w_limit = self.w_max if w_limit is None else float(w_limit)
        if not all(math.isfinite(v) and v > 0 for v in (self.v_limit, self.w_limit)):
            raise ValueError(f"platform limits must be finite numbers > 0, got v_limit={v_limit}, w_limit={w_limit}")
        self._v_out = np.float32(self.v_limit * 0.5)  # v = v_limit (tanh(a0) + 1) / 2
        self._w_out = np.float32(self.w_limit)
        self._vel_in = np.array([self.v_max / self.v_limit, self.w_max / self.w_limit], np.float32)
        w = {k: np.asarray(v, np.float32) for k, v in weights.items()}
        for k, v in w.items():
            if not np.isfinite(v).all():
                raise ValueError(f"weights.npz: {k} has {int(v.size - np.isfinite(v).sum())} non-finite value(s); "
                                 f"re-export the policy from a good checkpoint")
        norm = spec["normalisation"]
        # scans / max_range (SPEC) is folded into the first layer; the log encoding (older exports:
        # linear) is applied to the ranges before it, as lstp_jax.networks.encode_ranges does
        self.range_encoding = str(norm.get("range_encoding", "linear"))
        self.range_floor = float(norm.get("range_floor", 0.18))
        if self.range_encoding == "linear":
            self._scan_scale = 1.0 / float(norm["max_range"])
        elif self.range_encoding == "log":
            if not 0 < self.range_floor < float(norm["max_range"]):
                raise ValueError(f"policy.json: normalisation.range_floor = {self.range_floor} must lie in "
                                 f"(0, max_range = {norm['max_range']})")
            self._scan_scale = 1.0
            self._log_floor = np.float32(self.range_floor)
            self._log_scale = np.float32(1.0 / math.log(float(norm["max_range"]) / self.range_floor))
        else:
            raise ValueError(f"policy.json: normalisation.range_encoding = {self.range_encoding!r} is unknown; "
                             f"allowed: linear, log")
        # the stall clock (a network trained with --stall-input; older exports: none): a fifth state
        # entry, min(stall / stall_scale, 1), computed here; its kernel row is read unscaled
        self.stall_input = bool(norm.get("stall_input", False))
        self.stall_scale = float(norm.get("stall_scale", 10.0))
        self.stall_progress = float(lid.get("stall_progress", 0.1))
        self.control_dt = float(spec.get("control_dt", 1.0 / 15.0))
        if self.stall_input and not all(math.isfinite(v) and v > 0 for v in
                                        (self.stall_scale, self.stall_progress, self.control_dt)):
            raise ValueError(f"policy.json: normalisation.stall_scale = {self.stall_scale}, lidar.stall_progress = "
                             f"{self.stall_progress} and control_dt = {self.control_dt} must be finite numbers > 0")
        self._state_scale = np.array([1.0 / float(norm["goal_distance"]), 1.0 / float(norm["goal_heading"]),
                                      1.0 / float(norm["v"]), 1.0 / float(norm["w"])]
                                     + ([1.0] if self.stall_input else []), np.float64)
        if self.policy in ("lstp", "gru", "linear"):
            self._build_lstp(w, spec["layers"])
            self._forward = self._forward_lstp
        elif self.policy == "cnn":
            self._build_cnn(w, spec["layers"])
            self._forward = self._forward_cnn
        else:
            raise ValueError(f"unknown policy type {self.policy!r}; allowed: lstp, gru, linear, cnn")

    # -- loading ---------------------------------------------------------------------------
    @classmethod
    def load(cls, directory: str | Path, v_limit: float | None = None,
             w_limit: float | None = None) -> "Policy":
        """Read ``DIR/policy.json`` and ``DIR/weights.npz``; optional platform limits.

        Raises FileNotFoundError / ValueError naming the file for a missing, unreadable or
        non-finite export (weights or limits)."""
        d = Path(directory)
        if not (d / "policy.json").is_file():
            raise FileNotFoundError(f"{d / 'policy.json'}: no such file (export a checkpoint with "
                                    f"`python -m export CKPT --out {d}`)")
        try:
            spec = json.loads((d / "policy.json").read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"{d / 'policy.json'}: not valid JSON ({e})") from None
        if not isinstance(spec, dict):
            raise ValueError(f"{d / 'policy.json'}: not an exported lstp-jax policy")
        wf = d / spec.get("weights", {}).get("file", "weights.npz")
        try:
            with np.load(wf) as z:
                weights = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise FileNotFoundError(f"{wf}: no such file") from None
        except Exception as e:  # a damaged zip / npy member
            raise ValueError(f"{wf}: unreadable ({type(e).__name__}: {e})") from None
        return cls(spec, weights, v_limit=v_limit, w_limit=w_limit)

    # -- building (fold, fuse, pre-multiply; float64 products rounded once to float32) -------
    @staticmethod
    def _get(w: dict, key: str) -> np.ndarray:
        if key not in w:
            raise ValueError(f"weights.npz lacks {key!r} (has {sorted(w)[:8]}...)")
        return w[key].astype(np.float64)

    def _build_lstp(self, w: dict, layers: dict) -> None:
        g = self._get
        f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
        self._encoder = layers["encoder"]
        self._attention = bool(layers["attention"])
        s = self._scan_scale
        if self._encoder == "gru":
            # Per layer: wi_ext (D+1, 3H) = [W_i; b_i] (the input carries a trailing 1) and
            # wh_ext (H+1, 3H) = [W_h; (0, 0, b_hn)] (the state carries a trailing 1); the r and
            # z columns are halved so that tanh gives sigmoid(a) = (1 + tanh(a/2)) / 2 directly.
            self._gru = []
            for i in range(int(layers["gru_layers"])):
                wi, bi, wh, bhn = (g(w, f"gru_{i}/{n}") for n in ("wi", "bi", "wh", "bhn"))
                H = wh.shape[0]
                if i == 0:
                    wi = wi * s
                half = np.ones(3 * H)
                half[:2 * H] = 0.5
                wi_ext = np.vstack([wi, bi[None]]) * half
                wh_ext = np.vstack([wh, np.concatenate([np.zeros(2 * H), bhn])[None]]) * half
                self._gru.append((f32(wi_ext), f32(wh_ext)))
            self.hidden = self._gru[-1][1].shape[1] // 3
        elif self._encoder == "linear":
            self._frame = [(f32(g(w, "frame_0/kernel") * s), f32(g(w, "frame_0/bias"))),
                           (f32(g(w, "frame_1/kernel")), f32(g(w, "frame_1/bias")))]
            self.hidden = self._frame[-1][0].shape[1]
        else:
            raise ValueError(f"unknown encoder {self._encoder!r}")
        H = self.hidden
        a1, ba1 = g(w, "actor/dense_0/kernel"), g(w, "actor/dense_0/bias")
        a1_c, a1_s = a1[:H], a1[H:]
        bias = ba1.copy()
        if self._attention:
            qk, qb = g(w, "attention/query/kernel"), g(w, "attention/query/bias")  # (H, h, d), (h, d)
            kk = g(w, "attention/key/kernel")
            vk, vb = g(w, "attention/value/kernel"), g(w, "attention/value/bias")
            ok, ob = g(w, "attention/out/kernel"), g(w, "attention/out/bias")  # (h, d, H), (H,)
            nh, dh = qk.shape[1], qk.shape[2]
            if nh != int(layers["heads"]):
                raise ValueError(f"policy.json says {layers['heads']} heads, weights have {nh}")
            sc = 1.0 / math.sqrt(dh)
            self._heads, self._dh = nh, dh
            self._wq = f32(qk.reshape(H, nh * dh) * sc)
            self._bq = f32(qb.reshape(nh * dh) * sc)
            self._wk_t = f32(np.transpose(kk, (1, 2, 0)))  # (h, d, H)
            self._wv = f32(np.transpose(vk, (1, 0, 2)))  # (h, H, d)
            # out kernel times the actor's first layer (the part that reads C)
            wo = ok.reshape(nh * dh, -1)
            self._wo_a = f32(wo @ a1_c)  # (h*d, 256)
            bias += (vb.reshape(-1) @ wo + ob) @ a1_c
            self._wc_a = None
        else:
            self._wc_a = f32(a1_c)
        enc, benc = g(w, "state_enc/kernel"), g(w, "state_enc/bias")
        self._wenc = f32(enc * self._state_scale[:, None])
        self._benc = f32(benc)
        res, bres = g(w, "state_res/kernel"), g(w, "state_res/bias")
        self._wres_a = f32(res @ a1_s)
        bias += bres @ a1_s
        self._ba1 = f32(bias)
        self._a2 = (f32(g(w, "actor/dense_1/kernel")), f32(g(w, "actor/dense_1/bias")))
        self._a3 = (f32(g(w, "actor/dense_2/kernel")), f32(g(w, "actor/dense_2/bias")))

    def _build_cnn(self, w: dict, layers: dict) -> None:
        g = self._get
        f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
        self._convs = []
        L = self.beams
        for i, (k, st) in enumerate(zip(layers["kernels"], layers["strides"])):
            kern, b = g(w, f"conv_{i}/kernel"), g(w, f"conv_{i}/bias")  # (k, C_in, C_out)
            if i == 0:
                kern = kern * self._scan_scale
            L_out = (L - k) // st + 1
            idx = (np.arange(L_out) * st)[:, None] + np.arange(k)[None, :]  # (L_out, k)
            self._convs.append((idx, f32(kern.reshape(-1, kern.shape[-1])), f32(b)))
            L = L_out
        d0 = g(w, "dense_0/kernel")
        self._d0 = (f32(d0), f32(g(w, "dense_0/bias")))
        d1 = g(w, "dense_1/kernel")
        n0 = d0.shape[1]
        self._d1x = f32(d1[:n0])
        self._d1s = f32(d1[n0:] * self._state_scale[:, None])  # normalised state folded in
        self._bd1 = f32(g(w, "dense_1/bias"))
        self._act = (f32(g(w, "actor/kernel")), f32(g(w, "actor/bias")))

    # -- forward passes (float32 (B, F, N) scans, (B, 4) raw state) -> (B, 2) mean ------------
    @staticmethod
    def _gru_layer(x: np.ndarray, p) -> np.ndarray:
        """One GRU layer. x: (..., F, D+1) with x[..., D] == 1; returns (..., F, H+1), last
        column 1. Equations of flax.linen.GRUCell, h_0 = 0."""
        wi, wh = p
        H = wh.shape[1] // 3
        lead, F = x.shape[:-2], x.shape[-2]
        xi = (x.reshape(-1, x.shape[-1]) @ wi).reshape(lead + (F, 3 * H))
        out = np.empty(lead + (F, H + 1), np.float32)
        out[..., H] = 1.0
        half = np.float32(0.5)
        for t in range(F):
            xt = xi[..., t, :]
            if t == 0:  # h_0 = 0: the recurrent product is the bias row
                hh = np.empty_like(xt)
                hh[...] = wh[H]
            else:
                hh = out[..., t - 1, :] @ wh
            rz, hn = hh[..., :2 * H], hh[..., 2 * H:]
            rz += xt[..., :2 * H]
            np.tanh(rz, out=rz)
            rz *= half
            rz += half  # r, z
            hn *= rz[..., :H]  # r * (h W_hn + b_hn)
            hn += xt[..., 2 * H:]
            n = np.tanh(hn, out=hn)
            hnew = out[..., t, :H]  # h' = (1 - z) n + z h = n + z (h - n)
            if t == 0:
                np.multiply(rz[..., H:], n, out=hnew)
                np.subtract(n, hnew, out=hnew)
            else:
                np.subtract(out[..., t - 1, :H], n, out=hnew)
                hnew *= rz[..., H:]
                hnew += n
        return out

    def _forward_lstp(self, scans: np.ndarray, state: np.ndarray) -> np.ndarray:
        """scans (..., F, N) float32, state (..., 4) raw -> action mean (..., 2)."""
        lead, (F, N) = scans.shape[:-2], scans.shape[-2:]
        H = self.hidden
        if self._encoder == "gru":
            hs = np.empty(lead + (F, N + 1), np.float32)
            hs[..., :N] = scans
            hs[..., N] = 1.0
            for p in self._gru:
                hs = self._gru_layer(hs, p)
            hs = hs[..., :H]
        else:
            x = scans.reshape(-1, N)
            for k, b in self._frame:
                x = x @ k
                x += b
                x = _elu(x)
            hs = x.reshape(lead + (F, H))
        last = hs[..., -1, :]
        if self._attention:
            nh, dh = self._heads, self._dh
            q = last @ self._wq
            q += self._bq  # (..., h*d), already scaled by 1/sqrt(d)
            qt = (q.reshape(lead + (nh, 1, dh)) @ self._wk_t)[..., 0, :]  # (..., h, H)
            logits = qt @ np.swapaxes(hs, -1, -2)  # (..., h, F)
            logits -= logits.max(axis=-1, keepdims=True)
            p = np.exp(logits, out=logits)
            p /= p.sum(axis=-1, keepdims=True)
            ctx = p @ hs  # (..., h, H)
            vals = (ctx[..., None, :] @ self._wv)[..., 0, :]  # (..., h, d)
            a1 = vals.reshape(lead + (nh * dh,)) @ self._wo_a
        else:
            a1 = last @ self._wc_a
        e = state @ self._wenc
        e += self._benc
        u = _elu(e)
        u += e
        a1 += u @ self._wres_a
        a1 += self._ba1
        x = _elu(a1)
        x = x @ self._a2[0]
        x += self._a2[1]
        x = _elu(x)
        mean = x @ self._a3[0]
        mean += self._a3[1]
        return mean

    def _forward_cnn(self, scans: np.ndarray, state: np.ndarray) -> np.ndarray:
        """scans (..., F, N) float32, state (..., 4) raw -> action mean (..., 2)."""
        lead = scans.shape[:-2]
        x = np.swapaxes(scans, -1, -2)  # (..., N, F): frames are the channels
        for idx, kern, b in self._convs:
            patches = x[..., idx, :]  # (..., L_out, k, C_in)
            x = patches.reshape(-1, kern.shape[0]) @ kern
            x += b
            x = _relu(x).reshape(lead + (idx.shape[0], kern.shape[1]))
        x = x.reshape(lead + (-1,)) @ self._d0[0]
        x += self._d0[1]
        x = _relu(x)
        y = x @ self._d1x
        y += state @ self._d1s
        y += self._bd1
        y = _relu(y)
        mean = y @ self._act[0]
        mean += self._act[1]
        return mean

    # -- public API --------------------------------------------------------------------------
    def _prepare(self, frames, goal, vel, stall=None):
        frames = self._encode(clean_ranges(frames, self.max_range))
        single = frames.ndim == 2
        if single:
            frames = frames[None]
        goal = np.asarray(goal, np.float32).reshape(-1, 2) if single else np.asarray(goal, np.float32)
        vel = np.asarray(vel, np.float32).reshape(-1, 2) if single else np.asarray(vel, np.float32)
        if frames.ndim != 3 or frames.shape[1:] != (self.frames, self.beams):
            raise ValueError(f"frames must be ({self.frames}, {self.beams}) or "
                             f"(B, {self.frames}, {self.beams}); got {frames.shape}")
        B = frames.shape[0]
        if goal.shape != (B, 2) or vel.shape != (B, 2):
            raise ValueError(f"goal and vel must be ({B}, 2) (or (2,) for one frame stack); "
                             f"got {goal.shape}, {vel.shape}")
        for name, x in (("goal", goal), ("vel", vel)):
            if not np.isfinite(x).all():
                raise ValueError(f"{name} has non-finite values ({x.tolist() if x.size <= 8 else 'batch'}); "
                                 f"pass the measured values")
        if self.stall_input and stall is None:
            raise ValueError("this policy reads the stall clock (trained with --stall-input): pass stall=, the "
                             "seconds since the goal distance last fell lidar.stall_progress below its best "
                             "(StallClock, or Navigator, keeps it)")
        if not self.stall_input and stall is not None:
            raise ValueError("this policy has no stall input (trained without --stall-input): leave stall out")
        state = np.empty((B, 5 if self.stall_input else 4), np.float32)
        state[:, :2] = goal
        np.multiply(vel, self._vel_in, out=state[:, 2:4])
        if self.stall_input:
            s = np.asarray(stall, np.float32).reshape(-1)
            if s.shape not in ((1,), (B,)) or not np.isfinite(s).all():
                raise ValueError(f"stall must be a finite number of seconds per frame stack ({B}); got {stall!r}")
            state[:, 4] = np.minimum(np.maximum(s, np.float32(0.0)) / np.float32(self.stall_scale), np.float32(1.0))
        if single:  # unbatched arrays: numpy's matrix-vector paths are cheaper at batch 1
            return frames[0], state[0], True
        return frames, state, False

    def _encode(self, frames: np.ndarray) -> np.ndarray:
        """The ranges as the first layer reads them (``linear``: as they are, the scale is folded)."""
        if self.range_encoding == "linear":
            return frames
        x = np.log(np.maximum(frames, self._log_floor) / self._log_floor) * self._log_scale
        return np.minimum(x, np.float32(1.0))

    def action_mean(self, frames, goal, vel, stall=None) -> np.ndarray:
        """The Gaussian mean a (B, 2) (or (2,)) before the tanh mapping."""
        frames, state, single = self._prepare(frames, goal, vel, stall)
        return self._forward(frames, state)

    def act(self, frames, goal, vel, stall=None):
        """Deterministic command (v, w) for frame stack(s), goal [d, psi] and measured [v, w]
        (and, for a policy trained with ``--stall-input``, ``stall``: seconds, ``StallClock``).

        frames: (F, N) or (B, F, N) metres, oldest frame first; beams without a return (NaN,
        +-inf, negative) count as ``max_range`` and the rest are clipped to [0, max_range]
        (``clean_ranges``, as the LaserScan adapter does); goal: [distance, heading]
        (clipped/wrapped as ``goal_features`` does); vel: measured [v, w] of the platform.
        Returns floats for a single input, (B,) arrays for a batch; a non-finite goal or vel
        raises ValueError.
        """
        frames, state, single = self._prepare(frames, goal, vel, stall)
        t = np.tanh(self._forward(frames, state))
        v = (t[..., 0] + np.float32(1.0)) * self._v_out
        w = t[..., 1] * self._w_out
        if single:
            v, w = float(v), float(w)
            if not (math.isfinite(v) and math.isfinite(w)):
                raise ValueError("non-finite command from finite inputs: check the exported weights")
            return v, w
        if not (np.isfinite(v).all() and np.isfinite(w).all()):
            raise ValueError("non-finite command from finite inputs: check the exported weights")
        return v, w

    __call__ = act

    # -- cost model ----------------------------------------------------------------------------
    def flops_per_decision(self) -> int:
        """Floating-point operations of one batch-1 ``act`` (2 per multiply-add of every
        matrix product as this runtime computes it, plus one per element of each
        elementwise operation; transcendental functions counted as one)."""
        F = self.frames
        mm = 0  # multiply-adds
        ew = 0  # elementwise
        if self.policy == "cnn":
            for idx, kern, _ in self._convs:
                mm += idx.shape[0] * kern.size
                ew += 2 * idx.shape[0] * kern.shape[1]
            mm += self._d0[0].size + self._d1x.size + self._d1s.size + self._act[0].size
            ew += 2 * self._d0[0].shape[1] + 3 * self._d1x.shape[1] + 2 * 2
        else:
            if self._encoder == "gru":
                for wi, wh in self._gru:
                    H = wh.shape[1] // 3
                    mm += F * wi.size + (F - 1) * wh.size
                    ew += F * 3 * H + F * 14 * H  # bias add; gates (sigmoid 3/elem, tanh, mix)
            else:
                for k, _ in self._frame:
                    mm += F * k.size
                    ew += F * 4 * k.shape[1]
            H = self.hidden
            if self._attention:
                nh, dh = self._heads, self._dh
                mm += self._wq.size + nh * dh * H + 2 * nh * F * H + nh * H * dh + self._wo_a.size
                ew += self._wq.shape[1] + 5 * nh * F
            else:
                mm += self._wc_a.size
            mm += self._wenc.size + self._wres_a.size + self._a2[0].size + self._a3[0].size
            ew += 5 * self._wenc.shape[1] + 6 * self._ba1.size + 5 * self._a2[0].shape[1] + 2
        return int(2 * mm + ew + 8)

    def weight_bytes(self) -> int:
        """Bytes of the (fused, actor-only) float32 weights one decision reads."""
        def walk(x):
            if isinstance(x, np.ndarray):
                return x.nbytes if x.dtype == np.float32 else 0
            if isinstance(x, (list, tuple)):
                return sum(walk(y) for y in x)
            return 0
        return int(sum(walk(v) for k, v in vars(self).items() if k.startswith("_")))


# ------------------------------------------------------------------------------------------
# goal features and the frame stack
# ------------------------------------------------------------------------------------------
def goal_features(pose: Sequence[float], goal: Sequence[float], goal_clip: float = 4.0) -> np.ndarray:
    """[distance, heading] of ``goal`` (gx, gy) seen from ``pose`` (x, y, yaw), odometry frame.

    distance: ``min(d, goal_clip)`` floored at 1e-6 (the trained range is (0, goal_clip]);
    heading: ``atan2(gy - y, gx - x) - yaw`` wrapped to (-pi, pi], positive = goal on the left.
    """
    x, y, yaw = (float(p) for p in pose)
    dx, dy = float(goal[0]) - x, float(goal[1]) - y
    d = min(max(math.hypot(dx, dy), 1e-6), float(goal_clip))
    psi = float(wrap_angle(math.atan2(dy, dx) - yaw))
    return np.array([d, psi], np.float32)


class StallClock:
    """The stall clock of ``lstp_jax.env`` (``Observation.stall``): ``update(dist)`` once per control
    step with the current goal distance (a number, or an array with one per robot) returns the
    seconds since the distance last fell ``progress`` metres below its value at the last restart;
    a robot whose ``active`` is False keeps its clock. ``reset()`` at a new goal: the first
    ``update`` after it starts the clock at 0."""

    def __init__(self, progress: float, dt: float):
        self.progress, self.dt = float(progress), float(dt)
        self.reset()

    def reset(self) -> None:
        self._best, self._steps = None, None

    def update(self, dist, active=True):
        d = np.asarray(dist, np.float64)
        if self._best is None:
            self._best, self._steps = d.copy(), np.zeros(d.shape, np.int64)
        else:
            restart = d < self._best - self.progress
            self._best = np.where(restart, d, self._best)
            self._steps = np.where(restart, 0, self._steps + np.asarray(active, np.int64))
        seconds = self._steps * self.dt
        return float(seconds) if seconds.ndim == 0 else seconds


class Navigator:
    """Keeps the frame stack (every ``frame_stride``-th of the last pushed frames) and turns odometry + a goal
    into policy inputs.

    ``step(frame, pose, goal, vel)``: push ``frame`` (N,) metres onto the stack (the first frame
    after ``reset`` fills every slot), compute ``goal_features(pose, goal)`` and call
    ``policy.act(stack, goal_features, vel)``; ``vel`` is the measured (v, w).
    ``step_scan(...)`` does the same from a raw LaserScan via ``scan_to_frame``.
    """

    def __init__(self, policy: Policy):
        self.policy = policy
        # the scan history the stack is taken from: (frames - 1) * frame_stride + 1 frames, oldest first
        self._history = np.zeros(((policy.frames - 1) * policy.frame_stride + 1, policy.beams), np.float32)
        self._empty = True
        self.clock = StallClock(policy.stall_progress, policy.control_dt)  # read by --stall-input policies
        self._goal = None

    def reset(self) -> None:
        """Forget the frame stack and the stall clock (call at the start of every new run)."""
        self._empty = True
        self.clock.reset()

    @property
    def stack(self) -> np.ndarray:
        """The current (F, N) frame stack, oldest first (a copy): every ``frame_stride``-th frame
        of the history, counted back from the newest."""
        return self._history[::self.policy.frame_stride].copy()

    def push(self, frame) -> np.ndarray:
        frame = np.asarray(frame, np.float32)
        if frame.shape != (self.policy.beams,):
            raise ValueError(f"a frame has {self.policy.beams} beams; got shape {frame.shape}")
        if self._empty:
            self._history[:] = frame
            self._empty = False
        else:
            self._history[:-1] = self._history[1:]
            self._history[-1] = frame
        return self.stack

    def goal_features(self, pose, goal) -> np.ndarray:
        return goal_features(pose, goal, self.policy.goal_clip)

    def step(self, frame, pose, goal, vel) -> tuple[float, float]:
        stack = self.push(frame)
        feats = self.goal_features(pose, goal)
        if not self.policy.stall_input:
            return self.policy.act(stack, feats, np.asarray(vel, np.float32))
        g = tuple(float(x) for x in np.asarray(goal, np.float64).reshape(-1)[:2])
        if g != self._goal:  # a new goal restarts the clock
            self._goal = g
            self.clock.reset()
        stall = self.clock.update(math.hypot(g[0] - float(pose[0]), g[1] - float(pose[1])))
        return self.policy.act(stack, feats, np.asarray(vel, np.float32), stall=stall)

    def step_scan(self, ranges, angle_min: float, angle_increment: float, range_min: float,
                  range_max: float, pose, goal, vel, angle_offset: float = 0.0) -> tuple[float, float]:
        p = self.policy
        frame = scan_to_frame(ranges, angle_min, angle_increment, range_min, range_max,
                              beams=p.beams, fov=p.fov, max_range=p.max_range, angle_offset=angle_offset)
        return self.step(frame, pose, goal, vel)


# ------------------------------------------------------------------------------------------
# LaserScan adapter
# ------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=32)
def _scan_plan(n: int, angle_min: float, angle_increment: float, beams: int, fov: float) -> np.ndarray:
    """(beams, K) indices of the readings each trained beam takes the minimum over (padded
    with the sentinel index n); raises ValueError if the scan misses part of the FOV."""
    inc = float(angle_increment)
    if not (math.isfinite(inc) and inc != 0.0) or n < 1:
        raise ValueError(f"invalid LaserScan geometry: {n} readings, angle_increment={angle_increment}")
    eps = 1e-9
    theta = -fov / 2.0 + np.arange(beams) * (fov / (beams - 1))  # trained beam angles
    phi = angle_min + np.arange(n) * inc  # reading angles (relative to the heading)
    # coverage: is each trained beam within half an increment of the swept arc?
    step = abs(inc)
    sweep = (n - 1) * step
    if sweep + step < 2.0 * math.pi - eps:
        u = np.mod((theta - angle_min) * math.copysign(1.0, inc), 2.0 * math.pi)
        ok = (u <= sweep + step / 2 + eps) | (u >= 2.0 * math.pi - step / 2 - eps)
        if not ok.all():
            miss = np.flatnonzero(~ok)
            runs, start = [], miss[0]
            for a, b in zip(miss, np.append(miss[1:], -10)):
                if b != a + 1:
                    runs.append((start, a))
                    start = b
            desc = ", ".join(f"{math.degrees(theta[a]):.1f}..{math.degrees(theta[b]):.1f} deg (beams {a}-{b})"
                             for a, b in runs)
            lo, hi = sorted((angle_min, angle_min + (n - 1) * inc))
            raise ValueError(
                f"LaserScan does not cover the trained field of view (+-{math.degrees(fov / 2):.1f} deg "
                f"about the heading, counter-clockwise positive): missing {desc}; the scan spans "
                f"{math.degrees(lo):.1f}..{math.degrees(hi):.1f} deg")
    diff = np.abs(wrap_angle(phi[None, :] - theta[:, None]))  # (beams, n)
    member = diff <= (fov / (beams - 1)) / 2.0 + eps
    sel = []
    for i in range(beams):
        js = np.flatnonzero(member[i])
        if js.size == 0:  # interval holds no reading (a sparser scanner): the nearest one(s)
            js = np.flatnonzero(diff[i] <= diff[i].min() + eps)
        sel.append(js)
    plan = np.full((beams, max(len(js) for js in sel)), n, np.int64)
    for i, js in enumerate(sel):
        plan[i, :js.size] = js
    plan.setflags(write=False)
    return plan


def clean_ranges(ranges, max_range: float, range_min: float = 0.0, range_max: float = math.inf) -> np.ndarray:
    """Ranges as the policy was trained on them (float32, same shape): a reading that is no
    return -- NaN, +-inf, negative, below ``range_min`` or above ``range_max`` -- counts as
    ``max_range``; the rest are clipped to [0, max_range]. Used by ``Policy.act`` on its
    frames and by ``scan_to_frame`` on the raw LaserScan readings."""
    r = np.asarray(ranges, np.float32)
    mr = np.float32(max_range)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(r) | (r < 0) | (r < range_min) | (r > range_max)
    return np.clip(np.where(bad, mr, r), np.float32(0.0), mr)


def scan_to_frame(ranges, angle_min: float, angle_increment: float, range_min: float,
                  range_max: float, beams: int = 130, fov: float = math.pi, max_range: float = 4.0,
                  angle_offset: float = 0.0) -> np.ndarray:
    """A LaserScan -> the (beams,) float32 frame the policy was trained on (SPEC §2, §11).

    Trained beam i looks at ``-fov/2 + i*fov/(beams-1)`` relative to the heading (beam 0 on the
    right, angles counter-clockwise). Reading j of the scan is at
    ``angle_min + j*angle_increment + angle_offset`` (``angle_offset``: the sensor's yaw on the
    robot; scans may wrap, e.g. 0..2pi, and may run clockwise with a negative increment).

    **Interval sampling, minimum**: each trained beam takes the *minimum* reading over its
    angular interval ``[theta_i - s/2, theta_i + s/2]`` (s = fov/(beams-1), the trained beam
    spacing), the conservative choice that keeps thin obstacles visible; if the interval holds
    no reading (scanner sparser than the trained beams) it takes the *nearest* reading (the
    smaller of two equally near ones).
    Readings that are inf, NaN, negative, < range_min or > range_max (no return) count as
    ``max_range``; the result is clipped to [0, max_range] (``clean_ranges``, shared with
    ``Policy.act``). A scan whose arc misses part of
    the field of view (by more than half its increment) raises ValueError naming the angles.
    """
    r = np.asarray(ranges, np.float32).reshape(-1)
    plan = _scan_plan(int(r.size), float(angle_min) + float(angle_offset), float(angle_increment),
                      int(beams), float(fov))
    ext = np.empty(r.size + 1, np.float32)
    ext[:-1] = clean_ranges(r, max_range, range_min, range_max)
    ext[-1] = np.inf
    return ext[plan].min(axis=1)
