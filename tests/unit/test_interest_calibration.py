"""The robot's calibrated memory: the smoothed level it flags on, the memory file that `lookout
prepare --task tunnels` writes (round trip, every refusal leaves the model as it was) and its cache,
and the `lookout interest` refusal of a bad file before it connects to anything."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from lookout import interest as I
from lookout.config import Config, ConfigError
from lookout.interest import ConvAutoencoder, InterestModel, InterestOptions, LevelSmoother, MemoryFileError


def _model(**kw) -> InterestModel:
    torch.manual_seed(0)
    return InterestModel(ConvAutoencoder(channels=8, width=8), InterestOptions(memory_size=10, **kw))


def _codes(model: InterestModel, n: int = 6, seed: int = 1) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return model.encode(rng.integers(0, 256, (n, 96, 96, 3), dtype=np.uint8))


def test_the_smoother_is_the_exponential_moving_average_by_hand():
    s = LevelSmoother(0.6)
    assert s(1.0) == 1.0  # the first level as it is
    assert s(0.0) == pytest.approx(0.4)
    assert s(0.5) == pytest.approx(0.6 * 0.5 + 0.4 * 0.4)
    assert LevelSmoother(0.5).run([2.0, 0.0, 0.0]).tolist() == [2.0, 1.0, 0.5]
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="smoothing"):
            LevelSmoother(bad)


def test_flag_levels_score_a_fork_and_leave_the_memory_unchanged():
    m = _model()
    codes = _codes(m)
    before = m.memory.memory.clone()
    levels = m.flag_levels(codes, 0.6)
    assert torch.equal(m.memory.memory, before)
    # the same as the robot's loop: online read-then-write, smoothed
    f, smooth = m.fork(), LevelSmoother(0.6)
    assert np.allclose(levels, [smooth(f.online_code(c)) for c in codes])
    assert np.isfinite(levels).all()
    # one scene that stays: written online, its smoothed level falls frame by frame
    same = m.flag_levels(codes[:1].repeat(6, 1, 1, 1), 0.6)
    assert (np.diff(same) < 0).all(), same


def test_a_saved_memory_loads_back_with_its_threshold_and_reads_the_same(tmp_path):
    m = _model()
    m.short_term(codes=_codes(m))
    path = tmp_path / "mem.pt"
    I.save_memory(path, m, 0.0123, 0.6, "abc", {"val_f1": {"f1": 0.5}})
    fresh = _model()
    probe = _codes(m, 2, seed=9)
    assert fresh.interest(probe[0]) != pytest.approx(m.interest(probe[0]))
    cal = I.load_memory(path, fresh, 0.6, "abc")
    assert cal.threshold == 0.0123 and cal.report == {"val_f1": {"f1": 0.5}}
    assert torch.equal(fresh.memory.memory, m.memory.memory) and torch.equal(fresh.memory.usage, m.memory.usage)
    assert fresh.interest(probe[0]) == pytest.approx(m.interest(probe[0]), abs=1e-6)


def _refused(path, model, match, smoothing=0.6, digest="abc"):
    before = model.memory.memory.clone(), model.memory.usage.clone()
    with pytest.raises(MemoryFileError, match=match):
        I.load_memory(path, model, smoothing, digest)
    assert torch.equal(model.memory.memory, before[0]) and torch.equal(model.memory.usage, before[1])


def test_a_memory_file_for_another_encoder_other_settings_or_corrupt_is_refused_and_changes_nothing(
    tmp_path, monkeypatch
):
    m = _model()
    m.short_term(codes=_codes(m))
    good = tmp_path / "mem.pt"
    I.save_memory(good, m, 0.02, 0.6, "abc", {})
    _refused(tmp_path / "missing.pt", _model(), "no calibrated interest memory")
    _refused(good, _model(), "another encoder", digest="other")
    _refused(good, _model(), "smoothing", smoothing=0.3)
    _refused(good, _model(write_rate=0.5), "write_rate")
    (tmp_path / "garbage.pt").write_bytes(b"not a torch file")
    _refused(tmp_path / "garbage.pt", _model(), "unreadable")
    torch.save({"meta": "{}", "memory": torch.zeros(1)}, tmp_path / "foreign.pt")
    _refused(tmp_path / "foreign.pt", _model(), "not a Lookout interest memory")
    # the right tag and settings but cubes of another shape, or NaN cubes
    other = InterestModel(ConvAutoencoder(channels=8, width=8), InterestOptions(memory_size=10, patch=2))
    I.save_memory(tmp_path / "patch2.pt", other, 0.02, 0.6, "abc", {})
    blob = torch.load(tmp_path / "patch2.pt", weights_only=True)
    blob["meta"] = torch.load(good, weights_only=True)["meta"]
    torch.save(blob, tmp_path / "shape.pt")
    _refused(tmp_path / "shape.pt", _model(), "cubes are not float32")
    blob = torch.load(good, weights_only=True)
    blob["memory"][0, 0, 0, 0] = float("nan")
    torch.save(blob, tmp_path / "nan.pt")
    _refused(tmp_path / "nan.pt", _model(), "non-finite")
    monkeypatch.setattr(I, "MAX_MEMORY_FILE_BYTES", 100)
    _refused(good, _model(), "more than")
    with pytest.raises(ValueError, match="threshold"):
        I.save_memory(tmp_path / "bad.pt", m, float("nan"), 0.6, "abc", {})


def test_config_refuses_an_empty_memory_without_a_threshold_and_out_of_range_settings():
    Config().replace(**{"interest.memory_path": "empty", "interest.threshold": 0.2}).validate()
    for changes, match in (
        ({"interest.memory_path": "empty"}, "memory_path=empty"),
        ({"interest.threshold": 2.5}, "interest.threshold"),
        ({"interest.smoothing": 0.0}, "interest.smoothing"),
    ):
        with pytest.raises(ConfigError, match=match):
            Config().replace(**changes).validate()


def test_the_memory_cache_calibrates_once_and_again_for_other_settings(tmp_path):
    from lookout.envs import tunnels as T

    ae_path = tmp_path / "ae.pt"
    torch.manual_seed(0)
    I.save_autoencoder(ConvAutoencoder(channels=8, width=8), ae_path)
    ae = I.load_autoencoder(ae_path)
    ic = replace(Config().interest, tunnels_cache=str(tmp_path / "tunnels"), memory_size=10)
    path = tmp_path / "mem.pt"
    cal, p, fresh = T.load_or_calibrate_memory(ic, 5, ae, ae_path, path, length_m=12.0)
    assert fresh and p == path and 0.0 <= cal.threshold <= 2.0
    assert cal.report["val_frames"] > 0 and cal.report["train_frames"] > 0
    # the threshold is the best F1 on the validation tunnel's smoothed levels from that memory
    again, _, fresh2 = T.load_or_calibrate_memory(ic, 5, ae, ae_path, path, length_m=12.0)
    assert not fresh2 and again.threshold == cal.threshold
    _, _, fresh3 = T.load_or_calibrate_memory(replace(ic, smoothing=0.3), 5, ae, ae_path, path, length_m=12.0)
    assert fresh3


def test_lookout_interest_refuses_a_bad_memory_file_before_it_connects(tmp_path):
    ae_path = tmp_path / "ae.pt"
    I.save_autoencoder(ConvAutoencoder(channels=8, width=8), ae_path)
    bad = tmp_path / "mem.pt"
    bad.write_bytes(b"garbage")
    # the router is never started: the refusal must come first, with a clear message
    argv = [sys.executable, "-m", "lookout.cli", "interest", "--robot-id", "r9", "--router", "tcp/127.0.0.1:9"]
    argv += ["--set", f"interest.encoder_path={ae_path}", "--set", f"interest.memory_path={bad}"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "unreadable memory file" in r.stderr + r.stdout
