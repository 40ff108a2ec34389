"""The upload checks as an attacker sees them: generated spellings of every reference, generated
zips, PLY headers and OBJ/MTL lines. No variant may name a file outside the upload in what
reaches pymeshlab, and nothing but a refusal (UploadError, 4xx) may come out."""

from __future__ import annotations

import io
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.config import Settings
from service.uploads import UploadError, check_folder, check_upload

SETTINGS = Settings(data_dir=Path(tempfile.gettempdir()) / "mahf-fuzz-unused")
TRIANGLE = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"
PNG = (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x04\x00\x00\x00\x04\x08\x02\x00\x00"
       b"\x00&\x93\t)\x00\x00\x00\x13IDATx\x9cc\xfc\xcf\x80\x0f0\xe1\x95\x1d\xb1\x00\xa2\x1f"
       b"\x01\xb4\xa3\x0f\x9c\xc5\x00\x00\x00\x00IEND\xaeB`\x82")
CANONICAL_MTL = {"newmtl", "Ka", "Kd", "Ks", "Ke", "Ns", "Ni", "d", "Tr", "illum", "map_Kd"}
CANONICAL_OBJ = {"v", "vt", "vn", "f", "mtllib", "usemtl", "o", "g", "s"}
CANONICAL_PLY = {"ply", "format", "element", "property", "comment", "end_header"}

# how a keyword may be spelled to slip past a checker
keywords = st.sampled_from(["map_Kd", "map_kd", "MAP_KD", "mtllib", "MTLLIB", "TextureFile",
                            "texturefile", "map_Ka", "bump", "refl"])
glue = st.sampled_from(["", "\0", "\x01", "\x0b", "\x0c", "\r", "\x7f", "\t", " ", ":", "=",
                        "\u00a0", "\x85"])
separators = st.sampled_from([" ", "\t", "  ", ":", "\0", " \0 ", "="])
options = st.sampled_from(["", "-o 1 1 1 ", "-clamp on ", "-s 2 ", "-bm 0.5 ", "-type sphere "])
quotes = st.sampled_from(["", '"', "'"])


def outside_path(root: Path) -> str:
    return str(root / "outside" / "secret.png")


def spelled(keyword: str, before: str, after: str, separator: str, option: str, quote: str,
            target: str) -> str:
    return f"{before}{keyword}{after}{separator}{option}{quote}{target}{quote}"


def make_upload(folder: Path, obj_extra: str, mtl_line: str, ply_line: str | None) -> None:
    folder.mkdir(parents=True)
    (folder / "t.png").write_bytes(PNG)
    if ply_line is None:
        (folder / "m.mtl").write_bytes(f"newmtl a\n{mtl_line}\nmap_Kd t.png\n".encode(
            "utf-8", "surrogateescape"))
        (folder / "m.obj").write_bytes(f"mtllib m.mtl\n{obj_extra}\nusemtl a\n".encode(
            "utf-8", "surrogateescape") + TRIANGLE)
    else:
        (folder / "m.ply").write_bytes(
            f"ply\nformat ascii 1.0\n{ply_line}\nelement vertex 3\nproperty float x\n"
            "property float y\nproperty float z\nelement face 1\n"
            "property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
            "3 0 1 2\n".encode("utf-8", "surrogateescape"))


def canonical_only(folder: Path) -> None:
    """What check_folder left: only canonical lines, and references only to bare names."""
    present = {p.name for p in folder.iterdir()}
    for path in folder.iterdir():
        text = path.read_bytes()
        if path.suffix == ".mtl":
            for line in text.decode().splitlines():
                words = line.split()
                assert words[0] in CANONICAL_MTL, line
                assert "/" not in line and "\\" not in line, line
                if words[0] == "map_Kd":
                    assert len(words) == 2 and words[1] in present, line
        elif path.suffix == ".obj":
            for line in text.decode().splitlines():
                words = line.split()
                assert words[0] in CANONICAL_OBJ, line
                if words[0] == "mtllib":
                    assert all(w in present for w in words[1:]), line
        elif path.suffix == ".ply":
            head = text.split(b"end_header\n", 1)[0].decode()
            for line in head.splitlines():
                words = line.split()
                assert words[0] in CANONICAL_PLY, line
                if words[0] == "comment":
                    assert words[1] == "TextureFile" and words[2] in present, line
        for byte in b"\0\x01\x0b\x0c\x7f":
            if path.suffix in (".mtl", ".obj"):
                assert bytes([byte]) not in text


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(keyword=keywords, before=st.sampled_from(["", " ", "\t", "\0"]), after=glue,
       separator=separators, option=options, quote=quotes,
       where=st.sampled_from(["obj", "mtl", "ply_comment", "ply_obj_info"]))
def test_no_spelling_leaves_a_reference_outside_the_upload(keyword, before, after, separator,
                                                           option, quote, where):
    root = Path(tempfile.mkdtemp())
    try:
        line = spelled(keyword, before, after, separator, option, quote, outside_path(root))
        folder = root / "upload"
        make_upload(folder, line if where == "obj" else "",
                    line if where == "mtl" else "Kd 1 1 1",
                    None if where in ("obj", "mtl") else
                    (("comment " if where == "ply_comment" else "obj_info ") + line))
        try:
            check_folder(folder, SETTINGS, 0)
        except UploadError as error:
            assert 400 <= error.status < 500
            return
        canonical_only(folder)
    finally:
        shutil.rmtree(root, ignore_errors=True)


VARIANTS = [
    ("mtl", "map_Kd\0 {p}"), ("obj", "mtllib\0 {d}/x.mtl"), ("ply", "obj_info TextureFile {p}"),
    ("ply", "comment TextureFile:{p}"), ("mtl", "map_Kd -o 1 1 1 {p}"), ("mtl", "MAP_KD {p}"),
    ("mtl", "map_Kd\t{p}"), ("ply", "comment texturefile\t{p}"), ("mtl", 'map_Kd "{p}"'),
    ("mtl", "map_Ka {p}"), ("mtl", "bump {p}"), ("obj", "mtllib {d}/x.mtl"),
]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("strace") is None, reason="strace is not installed")
def test_the_loader_opens_nothing_outside_the_upload_at_the_system_call_level(tmp_path):
    """Every variant that passes the checks is loaded by pymeshlab under strace: no open()
    or openat() of the decoy files outside the upload folder."""
    decoys = tmp_path / "outside"
    decoys.mkdir()
    (decoys / "secret.png").write_bytes(PNG)
    (decoys / "x.mtl").write_bytes(f"newmtl a\nmap_Kd {decoys / 'secret.png'}\n".encode())
    meshes = []
    for number, (where, template) in enumerate(VARIANTS):
        line = template.format(p=decoys / "secret.png", d=decoys)
        folder = tmp_path / f"u{number}"
        make_upload(folder, line if where == "obj" else "", line if where == "mtl" else "Kd 1 1 1",
                    line if where == "ply" else None)
        try:
            upload = check_folder(folder, SETTINGS, 0)
        except UploadError:
            continue
        meshes.append(str(upload.mesh))
    assert len(meshes) >= 4   # the dropped spellings (obj_info, TextureFile:, map_Ka…) load
    script = ("import sys, pymeshlab\nfor path in sys.argv[1:]:\n    ms = pymeshlab.MeshSet()\n"
              "    ms.load_new_mesh(path)\n    print(ms.current_mesh().vertex_number())\n")
    log = tmp_path / "strace.log"
    out = subprocess.run(["strace", "-f", "-e", "trace=open,openat", "-o", str(log),
                          sys.executable, "-c", script, *meshes], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["3"] * len(meshes)
    opened = log.read_text()
    # pymeshlab changes into the mesh's folder and opens by relative name: count the loads,
    # and look for the decoys by name, which also catches relative references to them
    assert opened.count('openat(AT_FDCWD, "m.') >= len(meshes)
    assert "secret.png" not in opened and "x.mtl" not in opened


# -- structure-aware fuzzing: nothing but refusals ------------------------------------------

def write(folder: Path, files: dict[str, bytes]) -> None:
    """Files as the service's receiver leaves them, then the checks it runs."""
    for name, data in files.items():
        (folder / name).write_bytes(data)
    check_upload(folder, SETTINGS, sum(map(len, files.values())), zipped=False)


names = st.one_of(
    st.sampled_from(["m.obj", "m.ply", "m.mtl", "t.png", ".", "", "..", "a/../m.obj", "/abs.obj",
                     "a\\m.obj", "x.zip", "C:m.obj", "dir/", "é" * 200 + ".obj", "a" * 300,
                     "m .obj", " m.obj", "m.obj\0", "con.obj", "m.OBJ", "m.jpg"]),
    st.text(min_size=0, max_size=40))
contents = st.one_of(st.sampled_from([TRIANGLE, PNG, b"", b"\xff\xd8\xff", b"ply\n",
                                      b"newmtl a\nmap_Kd t.png\n"]), st.binary(max_size=300))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(members=st.lists(st.tuples(names, contents, st.sampled_from(
    [zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA])),
    max_size=6), corrupt=st.integers(min_value=-1, max_value=400))
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_generated_zips_are_refused_or_accepted_never_an_error(members, corrupt):
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data, method in members:
            info = zipfile.ZipInfo(name)
            info.compress_type = method
            archive.writestr(info, data)
    data = bytearray(buffer.getvalue())
    if 0 <= corrupt < len(data):
        data[corrupt] ^= 0x5A
    root = Path(tempfile.mkdtemp())
    try:
        (root / ".upload.zip").write_bytes(bytes(data))
        check_upload(root, SETTINGS, len(data), zipped=True)
    except UploadError as error:
        assert 400 <= error.status < 500
    finally:
        shutil.rmtree(root, ignore_errors=True)


ply_lines = st.one_of(
    st.sampled_from(["format ascii 1.0", "format binary_little_endian 1.0", "format foo 2.0",
                     "element vertex 3", "element face 1", "element vertex -1",
                     "element junk 2147483647", "element vertex 99999999999999999999",
                     "property float x", "property float y", "property float z",
                     "property list uchar int vertex_indices", "property list int int v",
                     "property bogus q", "comment TextureFile t.png", "comment TextureFile",
                     "obj_info x", "comment", "end_header", "element", "property"]),
    st.text(alphabet=st.characters(codec="latin-1"), max_size=30))
obj_lines = st.one_of(
    st.sampled_from(["v 0 0 0", "v 1 0 0", "v 0 1 0", "v nan 0 0", "v 1e400 0 0", "vt 0 0",
                     "vn 0 0 1", "f 1 2 3", "f 1/1 2/2 3/3", "f 1//1 2//1 3//1", "f -1 -2 -3",
                     "f 0 1 2", "f 1 2", "f 1/9 2 3", "f a b c", "mtllib m.mtl", "mtllib",
                     "usemtl a", "call x", "# c", "l 1 2", "g", "s off", "f 1/1/1/1 2 3",
                     "   ", "\t"]),
    st.text(alphabet=st.characters(codec="latin-1"), max_size=30))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lines=st.lists(ply_lines, max_size=14), body=st.binary(max_size=200))
def test_generated_ply_headers_are_refused_or_accepted_never_an_error(lines, body):
    root = Path(tempfile.mkdtemp())
    try:
        data = ("ply\n" + "\n".join(lines) + "\nend_header\n").encode("latin-1") + body
        write(root, {"m.ply": data, "t.png": PNG})
    except UploadError as error:
        assert 400 <= error.status < 500
    finally:
        shutil.rmtree(root, ignore_errors=True)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obj=st.lists(obj_lines, max_size=14), mtl=st.lists(st.one_of(st.sampled_from(
    ["newmtl a", "Kd 1 1 1", "Kd x", "map_Kd t.png", "map_Kd", "map_Kd -o", "map_Kd -o 1 t.png",
     "map_Kd ../t.png", "map_Kd m.obj", "illum 2", "  "]), st.text(max_size=30)), max_size=8))
def test_generated_obj_and_mtl_are_refused_or_accepted_never_an_error(obj, mtl):
    root = Path(tempfile.mkdtemp())
    try:
        write(root, {"m.obj": "\n".join(obj).encode("utf-8", "surrogatepass"),
                     "m.mtl": "\n".join(mtl).encode("utf-8", "surrogatepass"), "t.png": PNG})
    except UploadError as error:
        assert 400 <= error.status < 500
    finally:
        shutil.rmtree(root, ignore_errors=True)


text_mesh_lines = {
    ".off": ["  ", "OFF", "NCOFF", "COFF 3 1 0", "3 1 0", "0 0 0", "1 0 0", "0 1 0", "3 0 1 2",
             "3 0 1 9", "4 0 1 2", "3 0 1 2 255 0 0", "# c", "-1 1 0", "1e400 0 0", "OFF x"],
    ".stl": ["\t ", "solid s", "facet normal 0 0 1", "outer loop", "vertex 0 0 0", "vertex 1 0 0",
             "vertex 0 1 0", "endloop", "endfacet", "endsolid s", "facet normal x", "vertex 1",
             "include /etc/passwd"],
    ".xyz": [" ", "0 0 0", "1 0 0 0 0 1", "1,2,3", "1;2;3", "1 2 3 255 0 0", "// x y z", "# c",
             "3", "1 2", "1 2 x", "1e400 0 0", "1 2 3 4 5 6 7 8 9 10 11"],
}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(suffix=st.sampled_from([".off", ".stl", ".xyz", ".pts"]), data=st.data())
def test_generated_stl_off_and_point_clouds_are_refused_or_accepted_never_an_error(suffix,
                                                                                   data):
    pool = text_mesh_lines[".xyz" if suffix == ".pts" else suffix]
    lines = data.draw(st.lists(st.one_of(st.sampled_from(pool), st.text(
        alphabet=st.characters(codec="latin-1"), max_size=30)), max_size=14))
    body = "\n".join(lines).encode("latin-1")
    if suffix == ".stl" and data.draw(st.booleans()):  # a binary STL, maybe with a lying count
        count = data.draw(st.integers(0, 4))
        body = b"\0" * 80 + data.draw(st.integers(0, 2**32 - 1) | st.just(count)).to_bytes(
            4, "little") + data.draw(st.binary(max_size=260))
    root = Path(tempfile.mkdtemp())
    try:
        write(root, {f"m{suffix}": body})
    except UploadError as error:
        assert 400 <= error.status < 500
    finally:
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.parametrize(("name", "body"), [
    ("m.obj", b"v 0 0 0\n   \nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
    ("m.stl", b"solid s\n \t \nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
              b"vertex 0 1 0\nendloop\nendfacet\nendsolid\n"),
    ("m.off", b"OFF\n  \n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"),
    ("m.xyz", b"1 2 3\n  \n4 5 6\n"),
    ("m.mtl", "newmtl a\n\u0085\nmap_Kd t.png\n".encode()),  # white space to str.split
])
def test_lines_of_white_space_are_dropped_not_a_500(tmp_path, name, body):
    """A line of spaces once reached ``words[0]`` of an empty split: an IndexError, a 500."""
    files = {name: body}
    if name.endswith(".mtl"):
        files.update({"m.obj": b"mtllib m.mtl\n" + TRIANGLE, "t.png": PNG})
    write(tmp_path, files)
    assert b"\n  \n" not in (tmp_path / name).read_bytes()
