"""The on-disk spec cache: round trip, off switch, damaged files, keys in canonical form."""

from __future__ import annotations

import json

from pyfu_registry.spec_cache import CACHE_ENV, SpecCache, cache_dir, source_digest


def test_round_trip_and_canonical_keys(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "c"))
    cache = SpecCache("specs")
    assert cache.get({"a": 1}) is None
    cache.put({"b": [1, 2], "a": 1}, {"x": [3]})
    assert cache.get({"a": 1, "b": [1, 2]}) == {"x": [3]}  # key order does not matter
    assert cache.get({"a": 1, "b": [2, 1]}) is None
    cache.put({"a": 2}, 5)
    stored = json.loads((tmp_path / "c" / "specs.json").read_text())
    assert {k: v["value"] for k, v in stored.items()} == {'{"a":1,"b":[1,2]}': {"x": [3]}, '{"a":2}': 5}
    assert not list((tmp_path / "c").glob(".*.tmp"))


def test_an_edited_entry_is_named_and_not_used(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    cache = SpecCache("specs")
    cache.put({"model": "m"}, {"channels": [16, 24]})
    path = tmp_path / "specs.json"
    data = json.loads(path.read_text())
    data['{"model":"m"}']["value"]["channels"] = [16, 999]  # well-formed, wrong
    path.write_text(json.dumps(data))
    assert cache.get({"model": "m"}) is None
    err = capsys.readouterr().err
    assert str(path) in err and "does not match its digest" in err and '"model":"m"' in err


def test_off_switch_and_damaged_files(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(CACHE_ENV, "")
    assert cache_dir() is None
    SpecCache("specs").put({"a": 1}, 1)  # a no-op
    assert SpecCache("specs").get({"a": 1}) is None
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    for text in ("[1, 2]", "{bad", ""):
        (tmp_path / "specs.json").write_text(text)
        assert SpecCache("specs").get({"a": 1}) is None
    monkeypatch.delenv(CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "pyfu"


def test_an_unwritable_cache_is_skipped(tmp_path, monkeypatch) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(CACHE_ENV, str(blocker / "below"))  # a folder below a file cannot be made
    SpecCache("specs").put({"a": 1}, 1)
    assert SpecCache("specs").get({"a": 1}) is None


def test_source_digest_changes_with_the_file(tmp_path) -> None:
    source = tmp_path / "m.py"
    source.write_text("x = 1\n")
    before = source_digest(source)
    source.write_text("x = 2\n")
    assert len(before) == 12 and source_digest(source) != before


def test_a_timm_entry_of_the_wrong_types_is_not_trusted() -> None:
    from pyfu_plugins.backbones._timm_features import _cached_features

    good = {"indices": [1, 2], "channels": [16, 24], "strides": [[2, 4], [4, 8]]}
    assert _cached_features(good).channels == (16, 24)
    for bad in ({**good, "channels": [16, "24"]}, {**good, "channels": [16, 0]}, {**good, "strides": [[2, 4]]},
                {**good, "strides": [[2, 4], [4]]}, {**good, "extra": 1}, [1, 2]):
        assert _cached_features(bad) is None, bad
