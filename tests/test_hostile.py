"""Hostile input: fuzzed manifests and frame files, damaged and lying headers, and hostile
stacks thrown at the CLI. Every case must end in a clean `StackFormatError` (exit 2 and one
line from the CLI), never a crash, a hang, a traceback or an allocation for a lie."""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, synthetic_stack

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import shiftstack  # noqa: E402
from shiftstack.errors import StackFormatError  # noqa: E402
from shiftstack.io.exr import MAX_PIXELS, read_channels  # noqa: E402
from shiftstack.io.stackdir import load_frame, load_stack, parse_manifest  # noqa: E402

W, H = 8, 6


@pytest.fixture(scope="module")
def frame_bytes(tmp_path_factory):
    d = tmp_path_factory.mktemp("valid")
    shiftstack.save_stack(synthetic_stack(k=1, h=H, w=W, seed=1), d / "s")
    return (d / "s" / "frame_0000.exr").read_bytes()


def _load(tmp: Path, data: bytes):
    p = tmp / "frame.exr"
    p.write_bytes(data)
    try:
        out = load_frame(p, W, H)
    except StackFormatError as e:
        assert str(p) in str(e)
        return None
    assert out["color"].shape == (H, W, 3) and out["depth"].shape == (H, W)
    return out


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=10),
                                                                    children, max_size=5),
    max_leaves=30)

frame_entries = st.fixed_dictionaries(
    {"file": st.one_of(st.text(max_size=30), st.sampled_from(
        ["../x.exr", "/etc/passwd", "a/../../b.exr", "~root/x", "..\\\\x.exr", "", "ok.exr"])),
     "offset": st.one_of(json_values, st.lists(st.floats(allow_nan=True), min_size=2, max_size=2))},
    optional={"spp": json_values})
manifests = st.one_of(
    json_values,
    st.fixed_dictionaries(
        {"version": st.one_of(st.just(1), json_values), "width": json_values,
         "height": json_values, "frames": st.one_of(json_values, st.lists(frame_entries, max_size=4))},
        optional={"extra": json_values}))


@settings(max_examples=400, deadline=None)
@given(manifests)
def test_any_manifest_is_parsed_or_refused_cleanly(value):
    try:
        m = parse_manifest(value, "stack.json")
    except StackFormatError as e:
        assert str(e).startswith("stack.json")
        return
    assert m.width > 0 and m.height > 0 and m.frames
    for f in m.frames:
        assert all(math.isfinite(c) for c in f.offset)
        assert not f.file.startswith(("/", "~")) and ".." not in Path(f.file).parts


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, 10_000))
def test_truncated_frames_are_refused(tmp_path, frame_bytes, cut):
    cut = cut % len(frame_bytes)
    assert _load(tmp_path, frame_bytes[:cut]) is None


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 7)), min_size=1, max_size=8))
def test_bit_flipped_frames_load_or_are_refused(tmp_path, frame_bytes, flips):
    data = bytearray(frame_bytes)
    for pos, bit in flips:
        data[pos % len(data)] ^= 1 << bit
    _load(tmp_path, bytes(data))  # either outcome is fine; anything else fails the test


def _with_data_window(data: bytes, x1: int, y1: int, x0: int = 0, y0: int = 0) -> bytes:
    key = b"dataWindow\x00box2i\x00"
    at = data.index(key) + len(key)
    size = struct.unpack("<i", data[at:at + 4])[0]
    assert size == 16
    return data[:at + 4] + struct.pack("<4i", x0, y0, x1, y1) + data[at + 20:]


@pytest.mark.parametrize("window,match", [
    ((60000, 60000), "the manifest says 8x6"),
    ((2**31 - 1, 5), "the manifest says 8x6|not a readable"),
    ((-5, 5), "empty|not a readable"),
    ((7, 5, 10, 0), "empty|not a readable"),
])
def test_headers_that_lie_about_the_size_are_refused_before_allocating(tmp_path, frame_bytes,
                                                                       window, match):
    data = _with_data_window(frame_bytes, *window)
    p = tmp_path / "lie.exr"
    p.write_bytes(data)
    # In a child limited to 1 GB of address space: an allocation for 60000 x 60000 pixels
    # would fail there with a MemoryError instead of our error.
    code = (f"import sys; from pathlib import Path; from shiftstack.io.stackdir import load_frame\n"
            f"from shiftstack.errors import StackFormatError\n"
            f"try:\n    load_frame(Path({str(p)!r}), {W}, {H})\n"
            f"except StackFormatError as e:\n    print('refused:', e); sys.exit(0)\n"
            f"print('loaded'); sys.exit(1)\n")
    r = subprocess.run(["prlimit", "--as=1000000000", sys.executable, "-c", code],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "refused" in r.stdout and any(m in r.stdout for m in match.split("|"))
    assert r.stderr == ""


def test_a_header_larger_than_the_limit_is_refused_without_a_manifest(tmp_path, frame_bytes):
    p = tmp_path / "big.exr"
    p.write_bytes(_with_data_window(frame_bytes, 40000, 40000))
    assert 40001 * 40001 > MAX_PIXELS
    with pytest.raises(StackFormatError, match="more than the"):
        read_channels(p)


# ---------------------------------------------------------------------------------------
# Hostile stacks at the command line.

def _stack(tmp_path, name, edit=None, manifest=None):
    d = tmp_path / name
    shiftstack.save_stack(synthetic_stack(k=2, h=H, w=W, seed=2), d)
    m = json.loads((d / "stack.json").read_text())
    if edit:
        edit(m, d)
    (d / "stack.json").write_text(manifest if manifest is not None else json.dumps(m))
    return d


def _setattr(key, value):
    return lambda m, d: m.update({key: value})


HOSTILE = {
    "not-json": (None, "{ not json"),
    "json-array": (None, "[1, 2]"),
    "json-string": (None, '"stack"'),
    "empty-object": (None, "{}"),
    "version-2": (_setattr("version", 2), None),
    "width-string": (_setattr("width", "8"), None),
    "width-zero": (_setattr("width", 0), None),
    "height-negative": (_setattr("height", -6), None),
    "size-huge": (lambda m, d: m.update(width=60000, height=60000), None),
    "size-mismatch": (_setattr("width", 9), None),
    "frames-empty": (_setattr("frames", []), None),
    "frames-not-list": (_setattr("frames", {"a": 1}), None),
    "frame-not-object": (lambda m, d: m["frames"].__setitem__(0, "frame_0000.exr"), None),
    "offset-nan": (lambda m, d: m["frames"][0].update(offset=[float("nan"), 0.0]), None),
    "offset-inf": (lambda m, d: m["frames"][0].update(offset=[0.0, float("inf")]), None),
    "offset-short": (lambda m, d: m["frames"][0].update(offset=[0.1]), None),
    "offset-strings": (lambda m, d: m["frames"][0].update(offset=["0", "0"]), None),
    "frame-duplicated": (lambda m, d: m["frames"].__setitem__(1, dict(m["frames"][0])), None),
    "frame-missing": (lambda m, d: (d / "frame_0001.exr").unlink(), None),
    "file-parent": (lambda m, d: m["frames"][0].update(file="../frame_0000.exr"), None),
    "file-absolute": (lambda m, d: m["frames"][0].update(file="/etc/passwd"), None),
    "file-nested-parent": (lambda m, d: m["frames"][0].update(file="x/../../y.exr"), None),
    "file-symlink-out": (lambda m, d: (os.symlink("/etc/hostname", d / "link.exr"),
                                       m["frames"][0].update(file="link.exr")), None),
    "file-not-exr": (lambda m, d: (d / "frame_0000.exr").write_text("hello"), None),
    "file-empty": (lambda m, d: (d / "frame_0000.exr").write_bytes(b""), None),
    "file-truncated": (lambda m, d: (d / "frame_0001.exr").write_bytes(
        (d / "frame_0001.exr").read_bytes()[:700]), None),
    "file-folder": (lambda m, d: ((d / "frame_0001.exr").unlink(), (d / "frame_0001.exr").mkdir()), None),
    "file-symlink-loop": (lambda m, d: ((d / "frame_0001.exr").unlink(),
                                        os.symlink("frame_0001.exr", d / "frame_0001.exr")), None),
    "file-symlink-broken": (lambda m, d: ((d / "frame_0001.exr").unlink(),
                                          os.symlink("gone.exr", d / "frame_0001.exr")), None),
    "channel-missing": (lambda m, d: _drop_channel(d / "frame_0000.exr", "N.Y"), None),
}

#: What the one line says, where it must say what the path is.
SAYS = {"file-folder": "is a folder, not a file", "file-symlink-loop": "symbolic link loop",
        "file-symlink-broken": "symbolic link to gone.exr, which does not exist",
        "frame-missing": "file not found"}


def _drop_channel(path, name):
    from shiftstack.io.exr import read_channels, write_channels

    ch = read_channels(path)
    del ch[name]
    write_channels(path, ch)


@pytest.mark.parametrize("case", sorted(HOSTILE))
@pytest.mark.parametrize("command", ["denoise", "info"])
def test_hostile_stacks_get_one_clean_line(tmp_path, case, command):
    edit, manifest = HOSTILE[case]
    d = _stack(tmp_path, case, edit, manifest)
    args = [sys.executable, "-m", "shiftstack", command, str(d)]
    if command == "denoise":
        args += ["--out", str(tmp_path / "o.exr"), "--no-progress"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (case, r.stdout, r.stderr)
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"shiftstack {command}: error: ")
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert str(d) in r.stderr or "stack.json" in r.stderr
    assert SAYS.get(case, "") in r.stderr
    assert not (tmp_path / "o.exr").exists()


def test_extra_fields_are_kept_as_metadata(tmp_path):
    d = _stack(tmp_path, "extra", lambda m, d: (m.update(note={"any": [1, 2]}),
                                                m["frames"][0].update(exposure_ms=12)))
    s = load_stack(d)
    assert s.metadata["note"] == {"any": [1, 2]} and s.metadata["frames"][0]["exposure_ms"] == 12


@pytest.mark.slow
def test_atheris_finds_nothing_in_the_loaders(tmp_path, frame_bytes):
    pytest.importorskip("atheris")
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "frame.exr").write_bytes(frame_bytes)
    (tmp_path / "mcorpus").mkdir()
    m = {"version": 1, "width": 8, "height": 6,
         "frames": [{"file": "frame_0000.exr", "offset": [0.0, 0.0]}]}
    (tmp_path / "mcorpus" / "m.json").write_text(json.dumps(m))
    for target, c, runs in (("frame", corpus, 4000), ("manifest", tmp_path / "mcorpus", 20000)):
        r = subprocess.run([sys.executable, str(REPO / "fuzz" / "fuzz_frame.py"), target, str(c),
                            f"-runs={runs}", "-max_total_time=120", "-rss_limit_mb=2048"],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-3000:]
        assert "Done" in r.stderr
        assert not list(tmp_path.glob("crash-*")), target
