"""The one cache mechanism (mpahrl.artifact_cache) that region maps, spawn sets and reference
paths share: current files are reused, stale or damaged ones are reported with the build
command, or rebuilt where building is allowed."""

from __future__ import annotations

import json

import numpy as np
import pytest


def _kind():
    from mpahrl.artifact_cache import ArtifactKind
    from mpahrl.errors import StaleCacheError

    class StaleThing(StaleCacheError):
        pass

    return ArtifactKind("thing", "MPAHRL_THING_DIR", "things", "mpahrl build-things --layout {layout}", StaleThing)


def _save(path, value):
    np.savez(path, v=np.array(value), meta=np.array(json.dumps({"hash": "h1"})))


def _loader(kind, want="h1"):
    def load(path):
        with np.load(path) as z:
            kind.check(path, json.loads(str(z["meta"])), {"hash": want})
            return float(z["v"])

    return load


def test_load_or_build_reuses_current_rebuilds_stale_and_damaged(tmp_path):
    kind = _kind()
    f = kind.file(tmp_path, 3, "set_table", "00_pick.npz")
    assert f == tmp_path / "layout03" / "set_table" / "00_pick.npz"
    f.parent.mkdir(parents=True)
    built = []

    def build():
        built.append(1)
        return 2.0

    def get(allow_build=True, want="h1"):
        return kind.load_or_build(f, _loader(kind, want), build, _save, allow_build)

    with pytest.raises(FileNotFoundError, match="mpahrl build-things --layout 3"):
        get(allow_build=False)
    assert get() == 2.0 and len(built) == 1 and f.is_file()
    assert get() == 2.0 and len(built) == 1  # current: reused
    with pytest.raises(kind.error, match=r"hash is 'h1', expected 'h2'.*mpahrl build-things --layout 3"):
        get(allow_build=False, want="h2")
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])  # cut short
    with pytest.raises(kind.error, match="not a readable thing.*build-things"):
        get(allow_build=False)
    assert kind.load_current(f, _loader(kind)) is None
    assert get() == 2.0 and len(built) == 2  # rebuilt
    assert kind.load_current(f, _loader(kind)) == 2.0


def test_every_cache_kind_uses_the_mechanism(tmp_path):
    """Region maps, spawn sets and reference paths: a damaged file is the kind's typed error
    (a StaleCacheError naming its build command), never a raw zipfile error."""
    from mpahrl.errors import StaleCacheError
    from mpahrl.region_goal.storage import StaleRegionMapError
    from sims.scenes.path_cache import REFERENCE_PATHS
    from sims.scenes.region_cache import REGION_MAPS, region_loader
    from sims.scenes.spawn_sets import SPAWN_SETS, load_spawn_set

    assert REGION_MAPS.error is StaleRegionMapError
    for kind in (REGION_MAPS, SPAWN_SETS, REFERENCE_PATHS):
        assert issubclass(kind.error, StaleCacheError)
        assert len({REGION_MAPS.root(), SPAWN_SETS.root(), REFERENCE_PATHS.root()}) == 3
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(100))
    bad.write_bytes(bad.read_bytes()[:50])
    from mpahrl.region_goal.builder import RegionBuildConfig

    with pytest.raises(StaleRegionMapError, match="build-regions"):
        REGION_MAPS.read(bad, region_loader("r", "s", RegionBuildConfig(), None))
    with pytest.raises(SPAWN_SETS.error, match="not a readable spawn set.*build-spawns"):
        load_spawn_set(bad, "r", "s", 1, 0, "g")
