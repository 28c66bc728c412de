"""Checkpoints: SB3 policy weights as plain arrays plus JSON metadata, in one
``.npz`` file that loads without pickle and never executes code.

File layout (a numpy ``.npz`` zip):

- ``__meta__``: uint8 array holding UTF-8 JSON (:func:`metadata`): ``format`` =
  ``"alliance_marl.checkpoint"``, ``format_version``, ``kind`` (``rl-params`` or
  ``marl``), ``algo`` (``ppo``, ``sac``, ``maskable_ppo``, or ``ppo_rows``: PPO with
  the per-task network of :mod:`alliance_marl.train.row_policy`), ``activation``,
  ``net_arch`` (for ``ppo_rows``: ``n_rows``, ``n_cols``, ``n_out``, ``hidden``),
  ``spaces`` (observation and action space descriptions),
  ``config`` (the resolved env / tuning / training config), ``package_version``,
  ``training`` (wall time [s], env steps, learner steps, seed, ...), ``evaluation``,
  ``tensors`` (name → shape), ``sha256`` of the tensors and ``meta_sha256``: the
  SHA-256 of the canonical JSON of every other metadata entry (sorted keys, compact
  separators), which includes the tensors' digest. Together they cover the whole
  file: editing one setting (a scope, a decision period, a bound) is detected like
  editing a weight. They detect edits and corruption; they are not a signature.
- ``sb3/<name>``: every tensor of the SB3 policy's ``state_dict`` as float32.

Loading first reads the zip directory and refuses a file whose entries would
decompress to more than :data:`MAX_BYTES` (before decompressing anything), then uses
``numpy.load(allow_pickle=False)``; the metadata is JSON; tensor names, shapes,
dtypes and both checksums are validated. Format version 1 (no metadata checksum) is
refused; :func:`migrate` rewrites such a file as version 2 after checking its
tensors, for files whose metadata the user trusts. A corrupted, truncated or foreign
file raises :class:`CheckpointError` with the path and what is wrong. Inference needs
only numpy (:meth:`Checkpoint.actor`); :func:`load_sb3_model` rebuilds the SB3
model (torch, ``weights_only``-style: tensors are made from the arrays) to continue
training or to cross-check.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import zipfile
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from alliance_marl.train.nets import ACTOR_PREFIX, MlpActor, RowActor

__all__ = ["CheckpointError", "Checkpoint", "save_checkpoint", "load_checkpoint",
           "load_sb3_model", "update_metadata", "migrate", "describe_space",
           "space_from_description", "FORMAT", "MAX_BYTES"]

FORMAT = "alliance_marl.checkpoint"
FORMAT_VERSION = 2
MAX_BYTES = 64 * 2**20
"""Largest decompressed size of a checkpoint's entries [bytes] (the shipped ones are
below 1 MB)."""
KINDS = ("rl-params", "marl", "mappo", "ippo")
ROWS = "ppo_rows"
SET = "set_ppo"
ALGOS = (*ACTOR_PREFIX, ROWS, SET)
META_KEY = "__meta__"
PREFIX = "sb3/"


class CheckpointError(ValueError):
    """A checkpoint file is corrupted, truncated, foreign or inconsistent."""


def describe_space(space: spaces.Space) -> dict[str, Any]:
    """JSON description of a Box or Discrete space."""
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
                "low": np.asarray(space.low, dtype=float).ravel().tolist(),
                "high": np.asarray(space.high, dtype=float).ravel().tolist()}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    raise TypeError(f"cannot describe space {space!r}: expected Box or Discrete")


def space_from_description(d: Mapping[str, Any]) -> spaces.Space:
    if d.get("type") == "Box":
        shape = tuple(int(s) for s in d["shape"])
        low = np.asarray(d["low"], dtype=np.float32).reshape(shape)
        high = np.asarray(d["high"], dtype=np.float32).reshape(shape)
        return spaces.Box(low, high, dtype=np.dtype(d.get("dtype", "float32")))
    if d.get("type") == "Discrete":
        return spaces.Discrete(int(d["n"]))
    raise CheckpointError(f"unknown space description {d!r}")


def _digest(arrays: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _meta_digest(meta: Mapping[str, Any]) -> str:
    body = {k: v for k, v in meta.items() if k != "meta_sha256"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _write(p: str, meta: dict[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
    meta = {**meta, "meta_sha256": _meta_digest(meta)}
    blob = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    tmp = p + ".tmp.npz"
    np.savez_compressed(tmp, **{META_KEY: blob}, **{PREFIX + k: a for k, a in arrays.items()})
    os.replace(tmp, p)


def _algo_name(model: Any) -> str:
    if type(getattr(model, "policy", None)).__name__ == "RowActorCritic":
        return ROWS
    name = type(model).__name__
    return {"PPO": "ppo", "SAC": "sac", "MaskablePPO": "maskable_ppo"}.get(name, name.lower())


def _activation(model: Any) -> str:
    fn = model.policy_kwargs.get("activation_fn") if model.policy_kwargs else None
    if fn is None:
        return "relu" if _algo_name(model) == "sac" else "tanh"
    return fn.__name__.lower()


def _net_arch(model: Any) -> Any:
    if _algo_name(model) == ROWS:
        n_rows, n_cols, n_out, hidden, _ = model.policy._dims
        return {"n_rows": n_rows, "n_cols": n_cols, "n_out": n_out, "hidden": hidden}
    arch = (model.policy_kwargs or {}).get("net_arch")
    if arch is None:
        return None
    if isinstance(arch, Mapping):
        return {k: list(v) for k, v in arch.items()}
    return list(arch)


def save_checkpoint(path: str | os.PathLike, model: Any, kind: str,
                    config: Mapping[str, Any], training: Mapping[str, Any] | None = None,
                    evaluation: Mapping[str, Any] | None = None,
                    extra: Mapping[str, Any] | None = None) -> str:
    """Write ``model`` (an SB3 PPO / SAC / MaskablePPO) to ``path`` (``.npz`` added
    if missing) with its metadata; returns the path written."""
    algo = _algo_name(model)
    if algo not in ALGOS:
        raise ValueError(f"cannot checkpoint a {type(model).__name__}: expected PPO, SAC "
                         "or MaskablePPO")
    sd = model.policy.state_dict()
    arrays = {k: v.detach().cpu() for k, v in sd.items() if v.dtype.is_floating_point}
    return _save(path, {k: v.numpy() for k, v in arrays.items()}, kind=kind, algo=algo,
                 activation=_activation(model), net_arch=_net_arch(model),
                 spaces_={"observation": describe_space(model.observation_space),
                          "action": describe_space(model.action_space)},
                 config=config, training=training, evaluation=evaluation, extra=extra)


def save_arrays(path: str | os.PathLike, arrays: Mapping[str, np.ndarray], *, kind: str,
                algo: str, activation: str, net_arch: Mapping[str, Any],
                config: Mapping[str, Any], n_targets: int,
                training: Mapping[str, Any] | None = None,
                evaluation: Mapping[str, Any] | None = None) -> str:
    """Write a checkpoint of plain named arrays (networks trained outside SB3, e.g.
    ``set_ppo``: the MAPPO / IPPO set network, :mod:`alliance_marl.train.mappo`)."""
    if algo not in ALGOS:
        raise ValueError(f"checkpoint algo {algo!r}: expected one of {ALGOS}")
    return _save(path, arrays, kind=kind, algo=algo, activation=activation,
                 net_arch=_json_safe(net_arch),
                 spaces_={"observation": {"type": "Features"},
                          "action": describe_space(spaces.Discrete(int(n_targets)))},
                 config=config, training=training, evaluation=evaluation, extra=None)


def _save(path: str | os.PathLike, arrays: Mapping[str, np.ndarray], *, kind: str,
          algo: str, activation: str, net_arch: Any, spaces_: Mapping[str, Any],
          config: Mapping[str, Any], training: Mapping[str, Any] | None,
          evaluation: Mapping[str, Any] | None, extra: Mapping[str, Any] | None) -> str:
    from alliance_marl import __version__

    if kind not in KINDS:
        raise ValueError(f"checkpoint kind {kind!r}: expected one of {KINDS}")
    arrays = {k: np.asarray(v, dtype=np.float32) for k, v in arrays.items()}
    meta = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind, "algo": algo,
        "activation": activation, "net_arch": net_arch, "spaces": dict(spaces_),
        "config": _json_safe(config), "training": _json_safe(training or {}),
        "evaluation": _json_safe(evaluation or {}), "extra": _json_safe(extra or {}),
        "package_version": __version__,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "tensors": {k: list(a.shape) for k, a in arrays.items()},
        "sha256": _digest(arrays),
    }
    p = os.fspath(path)
    if not p.endswith(".npz"):
        p += ".npz"
    os.makedirs(os.path.dirname(os.path.abspath(p)), exist_ok=True)
    _write(p, meta, arrays)
    return p


def _json_safe(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, float) and (x != x or x in (float("inf"), float("-inf"))):
        return str(x)
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return str(x)


class Checkpoint:
    """A loaded, validated checkpoint: :attr:`meta` (dict) and :attr:`arrays`
    (state-dict name → float32 array)."""

    def __init__(self, path: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.path = path
        self.meta = meta
        self.arrays = arrays

    @property
    def kind(self) -> str:
        return self.meta["kind"]

    @property
    def algo(self) -> str:
        return self.meta["algo"]

    @property
    def config(self) -> dict[str, Any]:
        return self.meta["config"]

    def observation_space(self) -> spaces.Space:
        if self.algo == SET:
            raise CheckpointError(f"{self.path}: a set_ppo network reads event features "
                                  "(alliance_marl.train.events), not one Box")
        return space_from_description(self.meta["spaces"]["observation"])

    def action_space(self) -> spaces.Space:
        return space_from_description(self.meta["spaces"]["action"])

    def actor(self) -> MlpActor | RowActor | Any:
        """The deterministic actor in numpy (see :mod:`alliance_marl.train.nets`;
        ``set_ppo``: :class:`~alliance_marl.train.set_nets.SetActorNumpy`)."""
        if self.algo == SET:
            from alliance_marl.train.set_nets import SetActorNumpy

            params = {k[len("actor/"):]: v for k, v in self.arrays.items()
                      if k.startswith("actor/")}
            try:
                actor = SetActorNumpy(params)
            except (ValueError, KeyError) as exc:
                raise CheckpointError(f"{self.path}: cannot rebuild the actor: {exc}"
                                      ) from None
            arch = self.meta.get("net_arch") or {}
            if (actor.n_self, actor.n_task, actor.n_base, actor.hidden) != (
                    arch.get("n_self"), arch.get("n_task"), arch.get("n_base"),
                    arch.get("hidden")):
                raise CheckpointError(f"{self.path}: actor weights do not match net_arch "
                                      f"{arch}")
            return actor
        try:
            if self.algo == ROWS:
                arch = self.meta.get("net_arch") or {}
                actor = RowActor.from_state_dict(self.arrays, int(arch["n_rows"]),
                                                 int(arch["n_cols"]))
            else:
                actor = MlpActor.from_state_dict(self.arrays, self.algo,
                                                 self.meta["activation"])
        except (ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{self.path}: cannot rebuild the actor: {exc}") from None
        obs = self.meta["spaces"]["observation"]
        if obs["type"] != "Box" or actor.in_dim != int(np.prod(obs["shape"])):
            raise CheckpointError(f"{self.path}: actor input size {actor.in_dim} does not "
                                  f"match the observation space {obs.get('shape')}")
        act = self.meta["spaces"]["action"]
        n_out = int(act["n"]) if act["type"] == "Discrete" else int(np.prod(act["shape"]))
        if actor.out_dim != n_out:
            raise CheckpointError(f"{self.path}: actor output size {actor.out_dim} does not "
                                  f"match the action space ({n_out})")
        return actor

    def summary(self) -> dict[str, Any]:
        m = self.meta
        return {"path": self.path, "kind": m["kind"], "algo": m["algo"],
                "package_version": m.get("package_version"), "created": m.get("created"),
                "observation": m["spaces"]["observation"].get("shape"),
                "action": m["spaces"]["action"], "training": m.get("training", {}),
                "evaluation": m.get("evaluation", {}),
                "parameters": int(sum(int(np.prod(s)) for s in m["tensors"].values()))}


def load_checkpoint(path: str | os.PathLike, kind: str | None = None) -> Checkpoint:
    """Load and validate a checkpoint (optionally of ``kind``); raises
    :class:`CheckpointError` for anything but a sound alliance_marl checkpoint."""
    p = os.fspath(path)
    meta, arrays = _read(p)
    _validate(p, meta, arrays, kind)
    return Checkpoint(p, meta, arrays)


_READ_ERRORS = (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError)


def _unreadable(p: str, exc: BaseException) -> CheckpointError:
    return CheckpointError(f"{p}: not a readable alliance_marl checkpoint (corrupted, "
                           f"truncated or foreign file): {type(exc).__name__}: {exc}")


def _read(p: str) -> tuple[Any, dict[str, np.ndarray]]:
    """The metadata (parsed JSON) and tensors of a checkpoint file, unvalidated."""
    if not os.path.isfile(p):
        raise FileNotFoundError(f"checkpoint {p!r} does not exist")
    try:
        with zipfile.ZipFile(p) as zf:
            infos = zf.infolist()
            total = sum(i.file_size for i in infos)
            if total > MAX_BYTES:
                raise CheckpointError(f"{p}: its entries decompress to {total} bytes, more "
                                      f"than the {MAX_BYTES} a checkpoint may hold; refused "
                                      "unread")
            _check_members(p, zf, infos)
    except CheckpointError:
        raise
    except _READ_ERRORS as exc:
        raise _unreadable(p, exc) from None
    try:
        with np.load(p, allow_pickle=False) as z:
            files = list(z.files)
            if META_KEY not in files:
                raise CheckpointError(f"{p}: not an alliance_marl checkpoint (no "
                                      f"{META_KEY!r} entry; entries: {files[:5]})")
            raw = z[META_KEY]
            arrays = {k[len(PREFIX):]: z[k] for k in files if k.startswith(PREFIX)}
    except CheckpointError:
        raise
    except _READ_ERRORS as exc:
        raise _unreadable(p, exc) from None
    try:
        if raw.dtype != np.uint8 or raw.ndim != 1:
            raise ValueError(f"metadata entry has dtype {raw.dtype}, shape {raw.shape}")
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{p}: metadata is not valid JSON: {exc}") from None
    return meta, arrays


NPY_HEADER = 1024
"""Bytes allowed for a ``.npy`` member's header, above its declared data."""


def _check_members(p: str, zf: zipfile.ZipFile, infos: list[zipfile.ZipInfo]) -> None:
    """Each tensor member no larger than the shape the metadata declares for it (read
    from the zip directory and the small metadata member, before any tensor is
    decompressed)."""
    meta_name = META_KEY + ".npy"
    names = {i.filename: i for i in infos}
    if meta_name not in names:
        return  # not ours: load_checkpoint says so
    if names[meta_name].file_size > 4 * 2**20:
        raise CheckpointError(f"{p}: metadata entry of {names[meta_name].file_size} bytes; "
                              "refused unread")
    try:
        raw = np.load(zf.open(meta_name), allow_pickle=False)
        declared = json.loads(raw.tobytes().decode("utf-8")).get("tensors", {})
    except (ValueError, UnicodeDecodeError, AttributeError):
        return  # load_checkpoint reports the bad metadata
    if not isinstance(declared, dict):
        return
    for name, info in names.items():
        if name == meta_name:
            continue
        key = name[len(PREFIX):-len(".npy")] if name.startswith(PREFIX) and \
            name.endswith(".npy") else None
        shape = declared.get(key) if key is not None else None
        if not isinstance(shape, list) or not all(isinstance(d, int) and d >= 0
                                                  for d in shape):
            raise CheckpointError(f"{p}: entry {name!r} is not a tensor the metadata declares")
        allowed = 4 * int(np.prod(shape)) + NPY_HEADER
        if info.file_size > allowed:
            raise CheckpointError(f"{p}: entry {name!r} decompresses to {info.file_size} "
                                  f"bytes; its declared shape {shape} allows {allowed}; "
                                  "refused unread")


def _validate(p: str, meta: Any, arrays: dict[str, np.ndarray], kind: str | None) -> None:
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(f"{p}: format {fmt!r}, expected {FORMAT!r} (a foreign file?)")
    if meta.get("format_version") == 1:
        raise CheckpointError(f"{p}: format_version 1 has no metadata checksum, so edits "
                              "to its settings cannot be detected; if you trust the file, "
                              "rewrite it as version 2 with `alliance-marl train migrate "
                              f"{p}`")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{p}: format_version {meta.get('format_version')!r}; this "
                              f"package reads version {FORMAT_VERSION}")
    if meta.get("meta_sha256") != _meta_digest(meta):
        raise CheckpointError(f"{p}: metadata checksum mismatch (its settings were edited "
                              "or corrupted)")
    missing = [k for k in ("kind", "algo", "activation", "spaces", "config", "tensors",
                           "sha256") if k not in meta]
    if missing:
        raise CheckpointError(f"{p}: metadata lacks {missing}")
    if meta["kind"] not in KINDS:
        raise CheckpointError(f"{p}: kind {meta['kind']!r}, expected one of {KINDS}")
    if kind is not None and meta["kind"] != kind:
        raise CheckpointError(f"{p}: a {meta['kind']!r} checkpoint, expected {kind!r}")
    if meta["algo"] not in ALGOS:
        raise CheckpointError(f"{p}: algo {meta['algo']!r}, expected one of "
                              f"{sorted(ALGOS)}")
    want = meta["tensors"]
    if set(want) != set(arrays):
        raise CheckpointError(f"{p}: tensors {sorted(set(arrays) ^ set(want))} missing or "
                              "unexpected")
    for k, a in arrays.items():
        if a.dtype != np.float32 or list(a.shape) != list(want[k]):
            raise CheckpointError(f"{p}: tensor {k!r} has dtype {a.dtype}, shape "
                                  f"{list(a.shape)}; expected float32 {want[k]}")
        if not np.all(np.isfinite(a)):
            raise CheckpointError(f"{p}: tensor {k!r} holds non-finite values")
    if _digest(arrays) != meta["sha256"]:
        raise CheckpointError(f"{p}: tensor checksum mismatch (the file was modified or "
                              "corrupted)")


def update_metadata(path: str | os.PathLike, updates: Mapping[str, Any]) -> str:
    """Rewrite a checkpoint with top-level metadata entries replaced by ``updates``
    (e.g. ``{"evaluation": ...}``); the tensors and their checksum are kept."""
    ck = load_checkpoint(path)
    protected = {"format", "format_version", "tensors", "sha256", "kind", "algo"}
    bad = protected & set(updates)
    if bad:
        raise ValueError(f"update_metadata: {sorted(bad)} cannot be changed")
    meta = {**ck.meta, **_json_safe(dict(updates))}
    p = os.fspath(path)
    _write(p, meta, ck.arrays)
    return p


def migrate(path: str | os.PathLike) -> str:
    """Rewrite a format-1 checkpoint as format 2 (adds the metadata checksum). The
    tensors and their digest are checked first; the metadata is taken as it is, so
    migrate only files you trust. A format-2 file is left unchanged."""
    p = os.fspath(path)
    meta, arrays = _read(p)
    if isinstance(meta, dict) and meta.get("format_version") == FORMAT_VERSION:
        _validate(p, meta, arrays, None)
        return p
    if not isinstance(meta, dict) or meta.get("format_version") != 1:
        raise CheckpointError(f"{p}: not a format-1 alliance_marl checkpoint")
    _validate(p, {**meta, "format_version": FORMAT_VERSION,
                  "meta_sha256": _meta_digest({**meta, "format_version": FORMAT_VERSION})},
              arrays, None)
    _write(p, {**meta, "format_version": FORMAT_VERSION}, arrays)
    return p


def load_sb3_model(path: str | os.PathLike, env: Any = None, **kw: Any) -> Any:
    """Rebuild the SB3 model of a checkpoint and load its weights (torch tensors made
    from the arrays; nothing is unpickled). ``env`` is optional (needed to train on)."""
    ck = load_checkpoint(path)
    try:
        import torch
    except ImportError as exc:  # pragma: no cover - depends on extras
        raise ImportError("load_sb3_model needs torch: pip install 'alliance_marl[train]'"
                          ) from exc
    cls = _sb3_class(ck.algo)
    policy_kwargs: dict[str, Any] = {}
    policy: Any = "MlpPolicy"
    if ck.algo == ROWS:
        from alliance_marl.train.row_policy import RowActorCritic

        policy = RowActorCritic
        policy_kwargs.update({k: int(v) for k, v in ck.meta["net_arch"].items()})
    elif ck.meta.get("net_arch") is not None:
        policy_kwargs["net_arch"] = ck.meta["net_arch"]
    policy_kwargs["activation_fn"] = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[
        ck.meta["activation"]]
    if env is None:
        env = _space_env(ck.observation_space(), ck.action_space())
    if ck.algo == "sac":
        kw.setdefault("buffer_size", 10_000)  # SB3's 1e6 default allocates hundreds of MB
    model = cls(policy, env, policy_kwargs=policy_kwargs, device="cpu", verbose=0, **kw)
    sd = {k: torch.from_numpy(np.array(a)) for k, a in ck.arrays.items()}
    current = model.policy.state_dict()
    for k, v in current.items():  # non-float buffers are not stored
        if k not in sd:
            sd[k] = v
    model.policy.load_state_dict(sd, strict=True)
    return model


def _sb3_class(algo: str) -> Any:
    try:
        if algo == "maskable_ppo":
            from sb3_contrib import MaskablePPO

            return MaskablePPO
        import stable_baselines3 as sb3
    except ImportError as exc:  # pragma: no cover - depends on extras
        raise ImportError("loading an SB3 model needs stable-baselines3 and sb3-contrib: "
                          "pip install 'alliance_marl[train]'") from exc
    return {"ppo": sb3.PPO, ROWS: sb3.PPO, "sac": sb3.SAC}[algo]


def _space_env(obs: spaces.Space, act: spaces.Space) -> Any:
    """The smallest gymnasium env carrying two spaces (to build an SB3 model)."""
    import gymnasium

    class _SpaceEnv(gymnasium.Env):
        observation_space = obs
        action_space = act

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return obs.sample(), {}

        def step(self, action):
            return obs.sample(), 0.0, True, False, {}

    return _SpaceEnv()
