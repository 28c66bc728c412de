"""Checkpoints: round trips, numpy inference equals SB3, corrupted / foreign files."""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from alliance_marl.train.checkpoint import (  # noqa: E402
    CheckpointError,
    load_checkpoint,
    load_sb3_model,
    save_checkpoint,
)
from alliance_marl.train.tuning_env import ParamTuningEnv  # noqa: E402
from tests.train.helpers import tuning_kwargs  # noqa: E402

CONFIG = {"env_id": "timed_tasks_v0", "note": "test"}


def _model(algo):
    import stable_baselines3 as sb3

    env = ParamTuningEnv(**tuning_kwargs())
    if algo == "ppo":
        return sb3.PPO("MlpPolicy", env, policy_kwargs={"net_arch": [16, 16]}, n_steps=16,
                       batch_size=16, device="cpu", seed=0)
    return sb3.SAC("MlpPolicy", env, policy_kwargs={"net_arch": [16, 16]}, device="cpu",
                   seed=0, learning_starts=0, buffer_size=100)


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_round_trip_and_numpy_actor_matches_sb3(tmp_path, algo):
    model = _model(algo)
    model.learn(32)
    path = save_checkpoint(tmp_path / f"{algo}", model, "rl-params", CONFIG,
                           {"wall_time_s": 1.0, "env_steps": 10})
    assert path.endswith(".npz") and os.path.getsize(path) < 1_000_000
    ck = load_checkpoint(path, kind="rl-params")
    assert ck.meta["config"] == CONFIG and ck.algo == algo
    assert ck.meta["training"]["env_steps"] == 10
    sd = model.policy.state_dict()
    for k, a in ck.arrays.items():
        np.testing.assert_array_equal(a, sd[k].numpy())
    actor = ck.actor()
    obs = np.stack([model.observation_space.sample() for _ in range(8)])
    ref, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(actor.act(obs), ref, atol=1e-5)
    again = load_sb3_model(path)
    np.testing.assert_allclose(again.predict(obs, deterministic=True)[0], ref, atol=1e-6)


def test_maskable_round_trip_with_masks(tmp_path):
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import VecMonitor

    from alliance_marl.train.marl_env import MarlEnv
    from alliance_marl.train.vec_adapter import PettingZooVecEnv
    from tests.train.helpers import TINY_TIMED

    vec = VecMonitor(PettingZooVecEnv([lambda: MarlEnv("timed_tasks_v0", "thesis-1",
                                                       TINY_TIMED)]))
    model = MaskablePPO("MlpPolicy", vec, policy_kwargs={"net_arch": [16]}, n_steps=16,
                        batch_size=16, n_epochs=1, device="cpu", seed=0)
    model.learn(32)
    path = save_checkpoint(tmp_path / "m.npz", model, "marl", CONFIG)
    ck = load_checkpoint(path, kind="marl")
    obs = vec.reset()
    masks = vec.env_method("action_masks")
    ref, _ = model.predict(obs, action_masks=np.stack(masks), deterministic=True)
    np.testing.assert_array_equal(ck.actor().act(obs, np.stack(masks)), ref)
    vec.close()


def _saved(tmp_path):
    return save_checkpoint(tmp_path / "ok.npz", _model("ppo"), "rl-params", CONFIG)


def test_truncated_file_is_a_clear_error(tmp_path):
    path = _saved(tmp_path)
    data = open(path, "rb").read()
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupted, truncated or foreign"):
        load_checkpoint(bad)


def test_garbage_and_foreign_files_are_clear_errors(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a checkpoint at all" * 10)
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(junk)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    with pytest.raises(CheckpointError, match="not an alliance_marl checkpoint"):
        load_checkpoint(foreign)
    other_meta = tmp_path / "other.npz"
    blob = np.frombuffer(json.dumps({"format": "something.else"}).encode(), dtype=np.uint8)
    np.savez(other_meta, __meta__=blob)
    with pytest.raises(CheckpointError, match="foreign"):
        load_checkpoint(other_meta)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.npz")


def test_pickled_content_is_refused(tmp_path):
    evil = tmp_path / "evil.npz"
    np.savez(evil, __meta__=np.array([{"format": "alliance_marl.checkpoint"}], dtype=object))
    with pytest.raises(CheckpointError):
        load_checkpoint(evil)


def test_modified_tensor_fails_the_checksum(tmp_path):
    path = _saved(tmp_path)
    with np.load(path, allow_pickle=False) as z:
        entries = {k: z[k] for k in z.files}
    key = next(k for k in entries if k.startswith("sb3/action_net.weight"))
    entries[key] = entries[key] + 1.0
    tampered = tmp_path / "tampered.npz"
    np.savez(tampered, **entries)
    with pytest.raises(CheckpointError, match="checksum"):
        load_checkpoint(tampered)
    del entries[key]
    np.savez(tmp_path / "missing_tensor.npz", **entries)
    with pytest.raises(CheckpointError, match="missing or unexpected"):
        load_checkpoint(tmp_path / "missing_tensor.npz")


def test_corrupted_zip_member_is_a_clear_error(tmp_path):
    path = _saved(tmp_path)
    raw = bytearray(open(path, "rb").read())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("sb3/action_net.weight.npy")
    mid = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
    raw[mid] ^= 0xFF
    bad = tmp_path / "flipped.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError):
        load_checkpoint(bad)


def test_kind_mismatch(tmp_path):
    path = _saved(tmp_path)
    with pytest.raises(CheckpointError, match="expected 'marl'"):
        load_checkpoint(path, kind="marl")


def test_update_metadata_keeps_tensors(tmp_path):
    from alliance_marl.train.checkpoint import update_metadata

    path = _saved(tmp_path)
    before = load_checkpoint(path)
    update_metadata(path, {"evaluation": {"note": "later"}})
    after = load_checkpoint(path)
    assert after.meta["evaluation"] == {"note": "later"}
    assert after.meta["sha256"] == before.meta["sha256"]
    with pytest.raises(ValueError, match="cannot be changed"):
        update_metadata(path, {"sha256": "x"})


def _rewrite_meta(src, dst, change):
    with np.load(src, allow_pickle=False) as z:
        entries = {k: z[k] for k in z.files}
    meta = json.loads(entries["__meta__"].tobytes().decode())
    change(meta)
    entries["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(dst, **entries)
    return dst


@pytest.mark.parametrize("edit", [
    lambda m: m["config"].update(scope="team"),
    lambda m: m["config"].update(decision_period=0),
    lambda m: m.update(activation="relu"),
    lambda m: m["training"].update(wall_time_s=1.0),
])
def test_edited_metadata_fails_its_checksum(tmp_path, edit):
    path = _saved(tmp_path)
    bad = _rewrite_meta(path, tmp_path / "edited.npz", edit)
    with pytest.raises(CheckpointError, match="metadata checksum mismatch"):
        load_checkpoint(bad)
    # update_metadata is the supported way: it rewrites the checksum
    from alliance_marl.train.checkpoint import update_metadata

    update_metadata(path, {"evaluation": {"note": "re-evaluated"}})
    assert load_checkpoint(path).meta["evaluation"] == {"note": "re-evaluated"}


def test_format_1_is_refused_until_migrated(tmp_path):
    from alliance_marl.train.checkpoint import migrate
    from alliance_marl.train.cli import main as train_main

    path = _saved(tmp_path)

    def to_v1(m):
        m["format_version"] = 1
        del m["meta_sha256"]

    old = _rewrite_meta(path, tmp_path / "old.npz", to_v1)
    with pytest.raises(CheckpointError, match="train migrate"):
        load_checkpoint(old)
    assert train_main(["migrate", str(old)]) == 0
    ck = load_checkpoint(old)
    assert ck.meta["format_version"] == 2 and ck.meta["sha256"] == load_checkpoint(path).meta[
        "sha256"]
    assert migrate(old) == str(old)  # already format 2: unchanged

    def to_v1_tampered(m):
        to_v1(m)
        m["sha256"] = "0" * 64

    bad = _rewrite_meta(path, tmp_path / "bad.npz", to_v1_tampered)
    with pytest.raises(CheckpointError, match="checksum"):
        migrate(bad)  # the tensors are still checked


def test_a_compression_bomb_is_refused_before_it_is_decompressed(tmp_path, monkeypatch):
    import alliance_marl.train.checkpoint as ckmod

    bomb = tmp_path / "bomb.npz"
    np.savez_compressed(bomb, __meta__=np.zeros(10, np.uint8),
                        **{"sb3/w": np.zeros(2 * 2**20, np.float32)})  # 8 MB of zeros
    assert os.path.getsize(bomb) < 100_000
    monkeypatch.setattr(ckmod, "MAX_BYTES", 2**20)
    read = []
    monkeypatch.setattr(ckmod.np, "load", lambda *a, **k: read.append(a) or 1 / 0)
    with pytest.raises(CheckpointError, match="decompress to .* refused unread"):
        load_checkpoint(bomb)
    assert not read


def test_tuned_files_without_kwargs_or_text_are_clear_errors(tmp_path):
    from alliance_marl.train.static_tuning import tuned_alliance_kwargs

    no_kw = tmp_path / "t.json"
    no_kw.write_text(json.dumps({"kind": "tuned-constants"}))
    with pytest.raises(ValueError, match="alliance_kwargs"):
        tuned_alliance_kwargs(str(no_kw))
    binary = tmp_path / "b.json"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(ValueError, match="not JSON text"):
        tuned_alliance_kwargs(str(binary))


def test_a_member_larger_than_its_declared_shape_is_refused_unread(tmp_path):
    path = _saved(tmp_path)
    with np.load(path, allow_pickle=False) as z:
        entries = {k: z[k] for k in z.files}
    key = next(k for k in entries if k.startswith("sb3/action_net.weight"))
    entries[key] = np.zeros(10**6, np.float32)  # 4 MB of zeros: a small compressed file
    big = tmp_path / "big.npz"
    np.savez_compressed(big, **entries)
    with pytest.raises(CheckpointError, match="declared shape .* refused unread"):
        load_checkpoint(big)
    entries = {k: v for k, v in entries.items() if k != key}
    entries["sb3/extra"] = np.zeros(3, np.float32)
    np.savez(tmp_path / "extra.npz", **entries)
    with pytest.raises(CheckpointError, match="not a tensor the metadata declares"):
        load_checkpoint(tmp_path / "extra.npz")
