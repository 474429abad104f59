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


def test_the_default_folder_is_the_xdg_cache_or_the_homes(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "pyfu"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "pyfu"


def test_an_entry_digest_has_the_documented_form(tmp_path, monkeypatch) -> None:
    import hashlib

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    SpecCache("specs").put({"b": 1, "a": 2}, {"y": 1, "x": [1]})
    entry = json.loads((tmp_path / "specs.json").read_text())['{"a":2,"b":1}']
    text = '["{\\"a\\":2,\\"b\\":1}",{"x":[1],"y":1}]'  # [key text, value]: sorted keys, no spaces
    assert entry["digest"] == "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:20]


def test_a_refused_entry_is_named_in_one_line_with_its_key_cut_at_120(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    cache = SpecCache("specs")
    key = {"model": "m" * 200}
    cache.put(key, 1)
    path = tmp_path / "specs.json"
    data = json.loads(path.read_text())
    next(iter(data.values()))["value"] = 2
    path.write_text(json.dumps(data))
    assert cache.get(key) is None
    shown = json.dumps(key, separators=(",", ":"))[:120]
    assert capsys.readouterr().err == (f"pyfu: spec cache {path}: the entry for {shown} does not match its digest "
                                       "(edited or damaged); deriving it again\n")


def test_a_write_goes_through_a_temporary_beside_the_file_into_new_folders(tmp_path, monkeypatch) -> None:
    import os

    folder = tmp_path / "a" / "b"
    monkeypatch.setenv(CACHE_ENV, str(folder))
    moved = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda src, dst: (moved.append((src, dst)), real_replace(src, dst)))
    cache = SpecCache("specs")
    cache.put({"z": 1}, 1)
    cache.put({"a": 1}, 2)
    (source, target), _ = moved
    assert target == folder / "specs.json" and os.path.dirname(source) == str(folder)
    assert os.path.basename(source).startswith(".specs.json.") and source.endswith(".tmp")
    text = (folder / "specs.json").read_text()
    assert text.index('{\\"a\\":1}') < text.index('{\\"z\\":1}')  # the file's keys sorted


def test_a_failed_rename_leaves_no_temporary_and_the_cache_unchanged(tmp_path, monkeypatch) -> None:
    import os

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    cache = SpecCache("specs")
    cache.put({"a": 1}, 1)
    before = (tmp_path / "specs.json").read_text()

    def full_disk(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full_disk)
    cache.put({"b": 1}, 2)  # skipped silently: validation still works, only slower
    assert (tmp_path / "specs.json").read_text() == before and sorted(p.name for p in tmp_path.iterdir()) == ["specs.json"]
