"""The chunk cache of ``evaluate(cache_dir=...)``: data, never code; damaged or foreign entries recomputed."""

from __future__ import annotations

import logging
import pickle
import zipfile

import numpy as np
import pytest

from radar_odom.cache import SCHEMA_VERSION, ChunkCache, decode_chunk, encode_chunk
from radar_odom.egomotion.base import EgoMotion
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.evaluate import ChunkResult, EvaluationConfig, evaluate, rows_equal
from radar_odom.scenes.drive import DriveConfig

# Four frames of scene1 in two chunks; kellner gives valid estimates, ndt invalid ones with a
# reason, so both kinds go through the cache.
TINY = EvaluationConfig(
    scenes=("scene1",),
    frames=4,
    start_frame=100,
    methods=("kellner", "ndt"),
    fusion=("dead-reckoning",),
    chunk_frames=2,
    drive=DriveConfig(max_scatterers=40),
)
DIGEST = "d" * 64


@pytest.fixture(autouse=True)
def fixed_digest(monkeypatch):
    """Other edits of the working tree must not change the digest between two calls of a test."""
    import radar_odom.montecarlo

    monkeypatch.setattr(radar_odom.montecarlo, "source_digest", lambda exclude=(): DIGEST)


class _Counting:
    """A serial executor that counts the chunk jobs it runs."""

    def __init__(self):
        self.chunks = 0

    def map(self, fn, items, progress=False, desc=""):
        items = list(items)
        if fn.__name__ == "run_chunk":
            self.chunks += len(items)
        return [fn(x) for x in items]


def _chunk(rng: np.random.Generator) -> ChunkResult:
    valid = [
        EgoMotion(0.1 * k, rng.normal(size=3), rng.normal(size=3), np.diag(rng.uniform(0.1, 1, 6)), 20 + k, True, "kellner", {"inliers": 7})
        for k in range(3)
    ]
    invalid = [EgoMotion.invalid(0.1 * k, k, f"too few cells ({k})", "ndt") for k in range(3)]
    return ChunkResult(40, {"kellner": valid, "ndt": invalid}, {"kellner": 0.25, "ndt": 0.5}, 1.5)


def test_an_entry_holds_exactly_the_chunk_and_only_data():
    chunk = _chunk(np.random.default_rng(7))
    data = encode_chunk(chunk, DIGEST, "k1")
    back = decode_chunk(data, DIGEST, "k1", ("kellner", "ndt"), 3)
    assert back.start == 40 and back.simulate_s == 1.5 and back.seconds == {"kellner": 0.25, "ndt": 0.5}
    for m in ("kellner", "ndt"):
        for a, b in zip(chunk.estimates[m], back.estimates[m]):
            assert (a.time_s, a.n_detections, a.valid, a.method) == (b.time_s, b.n_detections, b.valid, b.method)
            np.testing.assert_array_equal(a.twist, b.twist)  # bit for bit, NaN included
            np.testing.assert_array_equal(a.covariance, b.covariance)
    assert back.estimates["ndt"][2].diagnostics == {"reason": "too few cells (2)"}
    assert back.estimates["kellner"][0].diagnostics == {}  # only the reason is kept
    # Every member is a plain numeric array: loadable with allow_pickle=False.
    import io

    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        assert all(npz[name].dtype.kind in "fiub" for name in npz.files)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(digest="e" * 64), "digest"),
        (dict(key="k2"), "key"),
        (dict(methods=("kellner",)), "methods"),
        (dict(frames=4), "frames"),
    ],
)
def test_a_foreign_entry_is_refused(change, match):
    data = encode_chunk(_chunk(np.random.default_rng(1)), DIGEST, "k1")
    expected = dict(digest=DIGEST, key="k1", methods=("kellner", "ndt"), frames=3) | change
    with pytest.raises(DataFormatError, match=match):
        decode_chunk(data, **expected)


def test_another_schema_version_is_refused(tmp_path):
    import io
    import json

    data = encode_chunk(_chunk(np.random.default_rng(2)), DIGEST, "k1")
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    meta = json.loads(bytes(arrays["meta"]).decode())
    meta["schema"] = SCHEMA_VERSION + 1
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    with pytest.raises(DataFormatError, match="schema"):
        decode_chunk(buffer.getvalue(), DIGEST, "k1")


def test_rerun_reuses_every_chunk_and_says_so(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="radar_odom.evaluate")
    first = evaluate(TINY, _Counting(), cache_dir=tmp_path / "cache")
    assert "reused 0 of 2 chunks" in caplog.text
    entries = sorted((tmp_path / "cache").glob("chunk-*.npz"))
    assert len(entries) == 2 and not list((tmp_path / "cache").glob("*.pkl"))
    caplog.clear()
    executor = _Counting()
    again = evaluate(TINY, executor, cache_dir=tmp_path / "cache")
    assert executor.chunks == 0 and "reused 2 of 2 chunks" in caplog.text
    assert rows_equal(again.rows, first.rows)  # exactly: the arrays go through bit for bit
    reasons = [e.diagnostics.get("reason") for e in again.method_run("scene1", "ndt").estimates]
    assert reasons == [e.diagnostics.get("reason") for e in first.method_run("scene1", "ndt").estimates]
    assert all(reasons)


@pytest.fixture(scope="module")
def filled(tmp_path_factory):
    """A cache folder filled by one run, and that run."""
    import radar_odom.montecarlo

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(radar_odom.montecarlo, "source_digest", lambda exclude=(): DIGEST)
        cache = tmp_path_factory.mktemp("filled") / "cache"
        return cache, evaluate(TINY, _Counting(), cache_dir=cache)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty", "pickle-bomb", "object-array"])
def test_a_damaged_entry_is_recomputed_with_a_warning_and_never_run(filled, tmp_path, caplog, damage):
    import shutil

    cache = tmp_path / "cache"
    shutil.copytree(filled[0], cache)
    first = filled[1]
    victim = sorted(cache.glob("chunk-*.npz"))[0]
    canary = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(canary), "w"))

    if damage == "truncate":
        victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    elif damage == "garbage":
        victim.write_bytes(np.random.default_rng(3).bytes(4000))
    elif damage == "empty":
        victim.write_bytes(b"")
    elif damage == "pickle-bomb":  # what the old cache would have executed
        victim.write_bytes(pickle.dumps(Payload()))
    else:  # a well-formed archive whose meta is a pickled object array
        with zipfile.ZipFile(victim, "w") as archive, archive.open("meta.npy", "w") as fh:
            np.lib.format.write_array(fh, np.array([Payload()], dtype=object), allow_pickle=True)
    caplog.set_level(logging.INFO)
    executor = _Counting()
    again = evaluate(TINY, executor, cache_dir=cache)
    assert not canary.exists()
    assert executor.chunks == 1
    assert rows_equal(again.rows, first.rows)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING and r.name == "radar_odom.cache"]
    assert len(warnings) == 1 and victim.name in warnings[0].getMessage()
    assert "reused 1 of 2 chunks" in caplog.text
    # The recomputed entry was rewritten and is good again.
    decode_chunk(victim, DIGEST, victim.stem.removeprefix("chunk-"), TINY.methods, 2)


def test_a_cache_dir_naming_a_file_is_a_config_error(tmp_path):
    path = tmp_path / "not-a-folder"
    path.write_text("x")
    with pytest.raises(ConfigError, match="not-a-folder.*file"):
        evaluate(TINY, _Counting(), cache_dir=path)
    with pytest.raises(ConfigError, match="file"):
        ChunkCache(path, DIGEST)


def test_a_cache_dir_whose_parent_is_missing_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        ChunkCache(tmp_path / "missing" / "cache", "digest")
    assert not (tmp_path / "missing").exists()
