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
    assert json.loads((tmp_path / "c" / "specs.json").read_text()) == {'{"a":1,"b":[1,2]}': {"x": [3]}, '{"a":2}': 5}
    assert not list((tmp_path / "c").glob(".*.tmp"))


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
