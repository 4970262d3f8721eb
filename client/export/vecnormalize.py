"""VecNormalize statistics for an export, read from `VecNormalize.save`'s pickle without running it.

`VecNormalize.save` pickles the wrapper (its running means and variances, clip and epsilon, the
observation space). `pickle.load` would call whatever the file names; here an unpickler that
resolves only numpy's array and dtype constructors (data, no code) and a dict class, and, for the
SB3 and Gymnasium classes such a file names (VecNormalize, RunningMeanStd, the spaces, and anything
of numpy.random: a space's seeded generator), inert records of their state. Nothing else
resolves: a file naming `os.system` or any other global is refused before anything is built. The statistics are then checked (numbers of the right shapes)
and put into a real VecNormalize (`VecNormalize.__setstate__` with those values only), whose own
`normalize_obs` gives the parity reference.

With `--trust-pickles` the file is loaded with `pickle.load`, as SB3 does.
"""
from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

from agentpkg.client.export.base import ExportError
from agentpkg.client.export.sb3_zip import TRUST_FLAG

MAX_BYTES = 64 * 1024 * 1024
_DATA = {  # constructors of data: arrays, dtypes and numpy scalars from their bytes, a Dict space's dict
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"), ("numpy", "ndarray"),
    ("numpy", "dtype"), ("collections", "OrderedDict"),
}
_RECORDED = {  # recorded as their state, never constructed
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
    ("gymnasium.spaces.box", "Box"), ("gymnasium.spaces.discrete", "Discrete"),
    ("gymnasium.spaces.multi_binary", "MultiBinary"), ("gymnasium.spaces.multi_discrete", "MultiDiscrete"),
    ("gymnasium.spaces.dict", "Dict"),
}
_RECORDED_MODULES = ("numpy.random.",)  # a space's seeded generator: its state is not needed, only recorded


class _Record:
    """Stands in for a class the file names: keeps the arguments and the state, runs nothing."""

    origin = ""
    args: tuple = ()
    state: Any = None

    def __init__(self, *args, **kwargs):
        self.args = args

    def __setstate__(self, state):
        self.state = state


class _Refused(Exception):
    pass


class _DataOnly(pickle.Unpickler):
    def __init__(self, file):
        super().__init__(file)
        self._records: dict[tuple[str, str], type] = {}

    def find_class(self, module: str, name: str):
        if (module, name) in _DATA:
            return super().find_class(module, name)
        if (module, name) in _RECORDED or module.startswith(_RECORDED_MODULES):
            return self._records.setdefault((module, name), type(name, (_Record,), {"origin": f"{module}.{name}"}))
        raise _Refused(f"{module}.{name}")

    def persistent_load(self, pid):
        raise _Refused(f"a persistent id {str(pid)[:40]!r}")


def _is(obj: object, name: str) -> TypeGuard[_Record]:
    return isinstance(obj, _Record) and obj.origin.endswith("." + name)


def _state(obj: _Record) -> dict:
    state = obj.state[0] if isinstance(obj.state, tuple) and obj.state else obj.state
    return state if isinstance(state, dict) else {}


def _array(value: object, where: str) -> np.ndarray:
    array = np.asarray(value) if isinstance(value, (np.ndarray, np.number, float, int)) else None
    if array is None or array.dtype.kind not in "fiu" or not np.all(np.isfinite(array)):
        raise ValueError(f"{where} is not an array of finite numbers")
    return array.astype(np.float64)


def _running_mean_std(obj: object, where: str):
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    if not _is(obj, "RunningMeanStd"):
        raise ValueError(f"{where} is not a RunningMeanStd")
    state = _state(obj)
    mean, var = _array(state.get("mean"), f"{where}.mean"), _array(state.get("var"), f"{where}.var")
    if mean.shape != var.shape or np.any(var < 0):
        raise ValueError(f"{where}: mean {mean.shape} and var {var.shape} differ in shape, or a variance is negative")
    rms = RunningMeanStd(shape=mean.shape)
    rms.mean, rms.var, rms.count = mean, var, float(_array(state.get("count", 1.0), f"{where}.count"))
    return rms


def _space(obj: object):
    """The saved observation space as a real Gymnasium space; None where the record is not one."""
    from gymnasium import spaces

    state = _state(obj) if isinstance(obj, _Record) else {}
    if _is(obj, "Box"):
        dtype = state.get("dtype")
        return spaces.Box(low=np.asarray(state["low"]), high=np.asarray(state["high"]),
                          dtype=dtype if isinstance(dtype, np.dtype) else np.float32)
    if _is(obj, "Discrete"):
        return spaces.Discrete(int(state["n"]), start=int(state.get("start", 0)))
    if _is(obj, "MultiBinary"):
        return spaces.MultiBinary(np.asarray(state["n"]).tolist())
    if _is(obj, "MultiDiscrete"):
        return spaces.MultiDiscrete(np.asarray(state["nvec"]), start=np.asarray(state.get("start", 0)))
    if _is(obj, "Dict"):
        members = state.get("spaces")
        if isinstance(members, dict) and all(isinstance(k, str) for k in members):
            converted = {key: _space(sub) for key, sub in members.items()}
            if all(sub is not None for sub in converted.values()):
                return spaces.Dict(converted)
    return None


def _statistics(root: object):
    from stable_baselines3.common.vec_env import VecNormalize

    if not _is(root, "VecNormalize"):
        raise ValueError(f"it holds a {type(root).__name__ if not isinstance(root, _Record) else root.origin}")
    state = _state(root)
    norm_obs, keys = state.get("norm_obs"), state.get("norm_obs_keys")
    if not isinstance(norm_obs, bool) or not (keys is None or (isinstance(keys, list)
                                                             and all(isinstance(k, str) for k in keys))):
        raise ValueError("its norm_obs / norm_obs_keys are not a flag and a list of names")
    raw = state.get("obs_rms")
    if raw is None and not norm_obs:
        obs_rms = None  # normalises rewards only: nothing of it reaches the policy
    elif isinstance(raw, dict):
        obs_rms = {str(k): _running_mean_std(v, f"obs_rms['{k}']") for k, v in raw.items()}
    else:
        obs_rms = _running_mean_std(raw, "obs_rms")
    values = {"norm_obs": norm_obs, "norm_reward": bool(state.get("norm_reward", False)), "norm_obs_keys": keys,
              "obs_rms": obs_rms, "epsilon": float(_array(state.get("epsilon"), "epsilon")),
              "clip_obs": float(_array(state.get("clip_obs"), "clip_obs")), "training": False,
              "observation_space": _space(state.get("observation_space"))}
    if values["epsilon"] <= 0 or values["clip_obs"] <= 0:
        raise ValueError("its epsilon and clip_obs must be positive")
    vecnorm = VecNormalize.__new__(VecNormalize)
    vecnorm.__setstate__(values)
    return vecnorm


def load_vecnormalize(path: Path, observation_space, *, trust_pickles: bool = False):
    """The VecNormalize statistics saved with `VecNormalize.save`, checked against the model's observations."""
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no such file", hint="Give the file that VecNormalize.save() wrote.")
    if path.stat().st_size > MAX_BYTES:
        raise ExportError(f"{path}: {path.stat().st_size:,} bytes is over {MAX_BYTES:,} for VecNormalize statistics")
    data = path.read_bytes()
    try:
        vecnorm = pickle.loads(data) if trust_pickles else _statistics(_DataOnly(io.BytesIO(data)).load())
    except _Refused as what:
        raise ExportError(f"{path}: it names {what}, which VecNormalize statistics never hold; nothing in it was "
                          "run", hint="Give the file that VecNormalize.save() wrote. If you made this file yourself "
                                      f"and it holds more, {TRUST_FLAG} loads it with pickle (that runs the code it "
                                      "names).") from None
    except Exception as error:  # a broken or foreign pickle can raise anything; the message is the diagnosis
        raise ExportError(f"{path}: not a saved VecNormalize ({type(error).__name__}: {error})",
                          hint="Give the file that VecNormalize.save() wrote.") from None
    if not isinstance(vecnorm, VecNormalize):
        raise ExportError(f"{path}: holds an object of type {type(vecnorm).__name__}, not a VecNormalize",
                          hint="Give the file that VecNormalize.save() wrote.")
    saved = getattr(vecnorm, "observation_space", None)
    if saved is not None and saved != observation_space:
        raise ExportError(f"{path}: normalises observations of {saved}, but the model observes {observation_space}")
    return vecnorm
