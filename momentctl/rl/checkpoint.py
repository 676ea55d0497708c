"""Resumable training checkpoints of :func:`momentctl.rl.train.train_ppo`.

A checkpoint is a controller archive (:meth:`momentctl.rl.controller.PPOController.save_to`) plus
``train_state.json`` -- the environments' robots and generators, the torch / numpy generator
states, the training configuration, the running ``VecNormalize`` statistics -- and the best
evaluated policy and the cloning data where there are any, taken between rollouts, so that a
resume continues bit-for-bit as if training had not stopped.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import torch as th

from .._io import FormatError, atomic_open
from ..controls import _jsonable

__all__ = ["save_checkpoint", "read_train_state", "check_resume_settings", "restore_train_state"]


def save_checkpoint(controller, path: Path, config: dict) -> Path:
    """Controller archive plus ``train_state.json`` (env, generators, config) -- see :func:`train_ppo`'s ``resume``."""
    model = controller.model
    state = {
        "num_timesteps": int(model.num_timesteps),
        "env": model.get_env().get_state(),
        "last_episode_starts": np.asarray(model._last_episode_starts, dtype=bool).tolist(),
        "torch_rng": th.get_rng_state().tolist(),
        "numpy_global_rng": _np_global_state(),
        "bc_rng": model.bc_rng.bit_generator.state if getattr(model, "bc_rng", None) is not None else None,
        "config": config,
        "vec_normalize": _vec_normalize_state(model.get_env()),
        "best_obs_normalization": getattr(controller, "_best_normalizer", None),
    }
    # Write the controller to memory, then add the training state, then move into place atomically.
    buf = io.BytesIO()
    controller.save_to(buf)
    with zipfile.ZipFile(buf, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("train_state.json", json.dumps(state))
        best = getattr(controller, "_best", None)
        if best is not None:
            pt = io.BytesIO()
            th.save({"score": best[0], "timesteps": best[1], "state_dict": best[2]}, pt)
            zf.writestr("best_policy.pt", pt.getvalue())
        if getattr(model, "bc_obs", None) is not None:
            # The cloning data of the warm start, which a resume would have to roll out again.
            npz = io.BytesIO()
            np.savez(npz, obs=model.bc_obs.numpy(), actions=model.bc_actions.numpy())
            zf.writestr("bc_data.npz", npz.getvalue())
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())
    return path


_TRAIN_STATE_KEYS = ("num_timesteps", "env", "torch_rng", "numpy_global_rng", "config")


def read_train_state(path) -> dict:
    """``train_state.json`` of a checkpoint, its keys checked (FormatError naming the file and field)."""
    try:
        with zipfile.ZipFile(path) as zf:
            if "train_state.json" not in zf.namelist():
                raise FormatError(
                    f"{path}: not a training checkpoint (no train_state.json; a final controller "
                    "archive cannot be resumed)"
                )
            state = json.loads(zf.read("train_state.json"))
    except (zipfile.BadZipFile, EOFError) as exc:
        raise FormatError(f"{path}: not a valid zip archive ({exc})") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: member train_state.json is not valid JSON ({exc})") from exc
    if not isinstance(state, dict):
        raise FormatError(f"{path}: member train_state.json must hold an object, found {type(state).__name__}")
    for k in _TRAIN_STATE_KEYS:
        if k not in state:
            raise FormatError(f"{path}: field train_state.{k} is missing")
    if not isinstance(state["config"], dict) or not isinstance(state["env"], dict):
        raise FormatError(f"{path}: fields train_state.config and train_state.env must be objects")
    n = state["num_timesteps"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise FormatError(f"{path}: field train_state.num_timesteps must be an integer >= 0, got {n!r}")
    return state


def check_resume_settings(path, saved_config: dict, saved_settings: dict, settings: dict) -> None:
    """A resume continues ONE run: refuse another seed, environment or hyperparameter, naming it."""
    saved = {**saved_settings, **saved_config}
    for key, value in settings.items():
        if key not in saved:
            continue  # a checkpoint written before this setting was stored
        old, value = saved[key], json.loads(json.dumps(_jsonable(value)))
        same = old == value
        if not same and isinstance(old, (int, float)) and isinstance(value, (int, float)):
            same = float(old) == float(value)
        if not same:
            raise ValueError(
                f"resume {path}: the checkpoint was trained with {key}={old!r}, this call has "
                f"{key}={value!r}; pass the same settings to continue it"
            )


def _vec_normalize_state(env):
    """Running statistics of a ``VecNormalize`` wrapper (None without one), for exact resumes."""
    if not hasattr(env, "obs_rms") or not hasattr(env, "ret_rms"):
        return None
    o, r = env.obs_rms, env.ret_rms
    return {
        "obs": [o.mean.tolist(), o.var.tolist(), float(o.count)],
        "ret": [float(r.mean), float(r.var), float(r.count)],
        "returns": env.returns.tolist(),
    }


def _set_vec_normalize_state(env, s) -> None:
    env.obs_rms.mean, env.obs_rms.var, env.obs_rms.count = np.array(s["obs"][0]), np.array(s["obs"][1]), s["obs"][2]
    env.ret_rms.mean, env.ret_rms.var, env.ret_rms.count = np.float64(s["ret"][0]), np.float64(s["ret"][1]), s["ret"][2]
    env.returns = np.array(s["returns"])


def _np_global_state():
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return [name, keys.tolist(), int(pos), int(has_gauss), float(cached)]


def _set_np_global_state(s):
    np.random.set_state((s[0], np.array(s[1], dtype=np.uint32), s[2], s[3], s[4]))


def restore_train_state(model, ctrl, env, path, state: dict, normalize: bool, n_envs: int) -> None:
    """Put a checkpoint's training state (``state``, :func:`read_train_state` of ``path``) back into a loaded run."""
    obs = env.set_state(state["env"])
    if normalize:
        _set_vec_normalize_state(env, state["vec_normalize"])
        obs = env.normalize_obs(obs)
    model._last_obs = obs
    starts = state.get("last_episode_starts")
    model._last_episode_starts = np.ones(n_envs, dtype=bool) if starts is None else np.array(starts, dtype=bool)
    model.num_timesteps = int(state["num_timesteps"])
    th.set_rng_state(th.tensor(state["torch_rng"], dtype=th.uint8))
    with zipfile.ZipFile(path) as zf:
        if "best_policy.pt" in zf.namelist():
            b = th.load(io.BytesIO(zf.read("best_policy.pt")), weights_only=True)
            ctrl._best = (float(b["score"]), int(b["timesteps"]), b["state_dict"])
            ctrl._best_normalizer = state.get("best_obs_normalization")
    _set_np_global_state(state["numpy_global_rng"])
    if state.get("bc_rng") is not None and getattr(model, "bc_rng", None) is not None:
        model.bc_rng.bit_generator.state = state["bc_rng"]
