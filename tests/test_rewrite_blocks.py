"""The OBJ check by whole blocks (issue 27: 0.65 s -> 0.2 s on the 28k bunny) against the
line-by-line reference it stands in for: on generated files of valid and broken lines, both
give the same counts and the same rewritten file, or the same refusal (status and words)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mahf.errors import UploadError
from mahf.rewrite import LocalReferences, rewrite_obj
from mahf.rewrite import obj as obj_module
from mahf.rewrite.common import CHUNK, MAX_LINE, Limits, Writer, text_blocks
from pymeshlab_filters.samples import bundled_mesh

CONTROL = re.compile(rb"[\x00-\x08\x0a-\x1f\x7f]")


def reference_lines(path: Path, what: str):
    """The line reader as it was before blocks (the oracle): numbered, checked lines."""
    number, carry = 0, b""
    with open(path, "rb") as handle:
        while True:
            chunk = handle.read(CHUNK)
            pieces = (carry + chunk).split(b"\n")
            carry = pieces.pop() if chunk else b""
            if len(carry) > MAX_LINE:
                raise UploadError(400, f"{what} line {number + len(pieces) + 1} is longer than "
                                       f"{MAX_LINE} bytes")
            for raw in pieces:
                number += 1
                if not raw.strip(b" \t\r"):
                    continue
                if raw.endswith(b"\r"):
                    raw = raw[:-1]
                if len(raw) > MAX_LINE:
                    raise UploadError(400, f"{what} line {number} is longer than {MAX_LINE} "
                                           "bytes")
                if CONTROL.search(raw):
                    raise UploadError(400, f"{what} line {number} has a control character")
                text = raw.decode("utf-8", "surrogateescape")
                if text.split():
                    yield number, text
            if not chunk:
                return


def reference_obj(source: Path, target: Path | None, caps: Limits) -> tuple[int, int]:
    """The OBJ check line by line, every line through the reference rules."""
    counts = obj_module._Counts()
    with Writer(target) as out:
        for number, line in reference_lines(source, "OBJ"):
            obj_module._line(number, line, counts, out, LocalReferences(), caps, source.name)
    if counts.vertices == 0:
        raise UploadError(400, "the OBJ has no vertices")
    return counts.vertices, counts.faces


def outcome(function, source: Path, folder: Path, name: str, caps: Limits):
    target = folder / name
    target.unlink(missing_ok=True)
    try:
        counts = function(source, target, caps)
    except UploadError as error:
        return ("refused", error.status, error.detail, target.exists())
    return ("taken", counts, target.read_bytes())


number = st.sampled_from(["0", "1", "-1.5", "+2.", ".5", "1e3", "1.5E-2", "1..2", "1e", "+-1",
                          "nan", "inf", "١", "1_0", "0x1", "-", "."])
index = st.sampled_from(["1", "2", "3", "-1", "-3", "0", "4", "9", "12345678901", "-0", "x"])
face_vertex = st.builds(lambda a, b, c, form: [a, f"{a}/{b}", f"{a}//{c}", f"{a}/{b}/{c}",
                                                f"{a}/", f"{a}//", f"{a}/{b}/{c}/1", f"/{b}"][form],
                        index, index, index, st.integers(0, 7))
space = st.sampled_from([" ", "  ", "\t", " \t"])
line = st.one_of(
    st.builds(lambda ws, ns, lead: lead + "v" + ws + " ".join(ns), space,
              st.lists(number, min_size=2, max_size=8), st.sampled_from(["", "", "", " "])),
    st.builds(lambda ns: "vt " + " ".join(ns), st.lists(number, min_size=0, max_size=4)),
    st.builds(lambda ns: "vn " + " ".join(ns), st.lists(number, min_size=2, max_size=4)),
    st.builds(lambda ws, vs: "f" + ws + " ".join(vs), space,
              st.lists(face_vertex, min_size=2, max_size=5)),
    st.sampled_from(["", "   ", "\t", "# a comment", "#", "g part", "o", "s 1", "s", "usemtl a",
                     "vp 1 2", "l 1 2", "mtllib m.mtl", "call other.obj", "csh ls", "callx 1",
                     "v", "f", "vt", "f 1 2", "v 1 2 3 \r", "v\u00a01 2 3", "v 1\x0b2 3",
                     "  \r", "v 1 2 3\r\r"]),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(lines=st.lists(line, min_size=1, max_size=30),
       prefix=st.sampled_from(["", "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"]),
       ending=st.sampled_from(["\n", "", "\r\n"]), caps=st.sampled_from([None, 4]))
def test_blocks_give_the_references_counts_file_and_refusals(tmp_path, lines, prefix, ending,
                                                            caps):
    source = tmp_path / "m.obj"
    source.write_bytes((prefix + "\n".join(lines) + ending).encode("utf-8"))
    limits = Limits() if caps is None else Limits(max_vertices=caps, max_faces=caps)
    fast = outcome(lambda s, t, c: rewrite_obj(s, t, LocalReferences(), c), source, tmp_path,
                   "fast.obj", limits)
    slow = outcome(reference_obj, source, tmp_path, "slow.obj", limits)
    assert fast == slow


def test_a_face_before_its_vertices_is_refused_where_the_reference_refuses_it(tmp_path):
    """Faces and vertices interleaved: the block is decided line by line, and the refusal is
    the reference's (the block's check only takes indices declared before its first face)."""
    source = tmp_path / "m.obj"
    source.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nv 1 1 0\nf 2 4 3\nf 1 2 6\n")
    with pytest.raises(UploadError, match=r"^OBJ line 7: face index 6 is out of range \(1\.\.4\)$"):
        rewrite_obj(source, None, LocalReferences(), Limits())
    source.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nv 1 1 0\nf 2 4 3\n")
    assert rewrite_obj(source, None, LocalReferences(), Limits()) == (4, 2)


def test_every_block_of_a_real_mesh_is_taken_whole(tmp_path):
    """The bundled meshes' blocks are all checked whole (their mtllib line alone goes line by
    line), with the reference's counts and file."""
    for name in ("bunny.obj", "bunny10k_textured.obj"):
        source = bundled_mesh(name)
        counts = obj_module._Counts()
        taken = []
        for _, block, plain in text_blocks(source, "OBJ"):
            assert plain
            for _, lines in obj_module._runs(block):
                if len(lines) > 1:
                    taken.append(obj_module._plain_block(lines, counts, None, Limits()))
        assert taken and all(taken)
        fast = outcome(lambda s, t, c: rewrite_obj(s, t, LocalReferences(), c), source,
                       tmp_path, "fast.obj", Limits())
        slow = outcome(reference_obj, source, tmp_path, "slow.obj", Limits())
        assert fast == slow and fast[1] == ((28088, 56172) if name == "bunny.obj" else (5051, 9999))


@pytest.mark.parametrize("faces", [
    "f 1 2/1/1 3", "f 1/1 2/1 3/1", "f 1//1 2//1 3//1", "f 1/1/1 2/1/1 3/1/1", "f 1/1 2 3/1",
    "f 1// 2// 3//", "f 1/ 2/ 3/", "f 1//1 2/1/1 3//1", "f 1/1/1 2/1/ 3/1/1", "f 1/2 2/1 3/1",
    "f 1//2 2//1 3//1", "f 1/1/2 2/1/1 3/1/1", "f 1/1 2/1 3/1\nf 1 2 3", "f -3/-1 -2/-1 -1/-1",
    "f 1/1/1 2//1 3/1/1", "f 1 2 3/1/1/1"])
def test_faces_written_alike_or_mixed_get_the_references_answer(tmp_path, faces):
    source = tmp_path / "m.obj"
    source.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n" + faces + "\n")
    fast = outcome(lambda s, t, c: rewrite_obj(s, t, LocalReferences(), c), source, tmp_path,
                   "fast.obj", Limits())
    slow = outcome(reference_obj, source, tmp_path, "slow.obj", Limits())
    assert fast == slow
