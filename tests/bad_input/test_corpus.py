"""The bad-input corpus (issue 17, item 3): every case gets a clear error naming the field and the
allowed range, exit code 2 where it is the user's input, and never a traceback.

Add a case as one line of ``cli.txt`` (a command line), as one file in ``files/`` (its first line
``# expect: EXIT | REGEX``; the file's name says how it is used: ``patient-*`` as a virtual
patient, ``protocol-*`` as a protocol, ``device-*`` as a CAN configuration), or as one line of
``LIBRARY`` below (the readers and filters that take files and signals)."""

import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from controller.emg import activation as A
from controller.errors import InputError
from server.app import cli
from server.storage import mocap as MC

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
DATA = ROOT / "tests" / "data"


def _cli_cases():
    for n, line in enumerate((HERE / "cli.txt").read_text().splitlines(), 1):
        if line.strip() and not line.lstrip().startswith("#"):
            code, regex, args = (part.strip() for part in line.split(" | ", 2))
            yield pytest.param(int(code), regex, args, id=f"cli.txt:{n}")


def _file_cases():
    use = {"patient": "protocol run peg-in-hole-short --patient {file}", "protocol": "protocol run {file}",
           "device": "serve --device-config {file} --no-ui"}
    for path in sorted((HERE / "files").iterdir()):
        first = path.read_text().splitlines()[0]
        assert first.startswith("# expect: "), f"{path.name}: the first line says what is expected"
        code, regex = first[len("# expect: "):].split(" | ", 1)
        yield pytest.param(int(code), regex, use[path.name.split("-")[0]].replace("{file}", shlex.quote(str(path))),
                           id=f"files/{path.name}")


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "random.mcap").write_bytes(np.random.default_rng(0).bytes(4096))
    (tmp / "text.mcap").write_text("t_s,q1\n0.0,0.1\n")
    (tmp / "truncated.mcap").write_bytes((DATA / "recording_before_per_arm_layout.mcap").read_bytes()[:3000])
    (tmp / "corrupt").mkdir()
    (tmp / "corrupt" / "clinic.db").write_bytes(b"SQLite format 3\x00" + np.random.default_rng(1).bytes(8192))
    return tmp


def _run(args: str, prepared, tmp_path, capsys) -> tuple[int, str]:
    words = [w.replace("{tmp}", str(prepared)).replace("{long_note}", "x" * 2001)
             for w in shlex.split(args)]
    if "--data" not in words:
        words = ["--data", str(tmp_path / "data")] + words
    try:
        code = cli.main(words)
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    out = capsys.readouterr()
    return code, out.out + out.err


@pytest.mark.parametrize("code, regex, args", list(_cli_cases()) + list(_file_cases()))
def test_bad_input_is_refused_clearly(code, regex, args, prepared, tmp_path, capsys):
    got, said = _run(args, prepared, tmp_path, capsys)
    assert "Traceback" not in said, said
    assert got == code, said
    assert re.search(regex, said), f"expected /{regex}/ in: {said}"
    if code == 2:
        assert "error:" in said  # argparse's or ours: one error line a user reads


def _bytes_file(tmp_path, name, data):
    p = tmp_path / name
    p.write_bytes(data)
    return p


LIBRARY = [  # (the field the error names, what raises it)
    ("bvh", lambda t: MC.read_bvh(_bytes_file(t, "x.bvh", b"this is not a BVH file\n"))),
    ("bvh", lambda t: MC.read_bvh(_bytes_file(t, "cut.bvh", (DATA / "mocap" / "137_26.bvh").read_bytes()[:2000]))),
    ("c3d", lambda t: MC.read_c3d(_bytes_file(t, "x.c3d", np.random.default_rng(2).bytes(5000)))),
    ("c3d", lambda t: MC.read_c3d(_bytes_file(t, "bvh.c3d", (DATA / "mocap" / "137_26.bvh").read_bytes()))),
    ("trunk_markers", lambda t: MC.read_c3d(DATA / "mocap" / "markers_analogs.c3d",
                                            trunk_markers=("NOPE", "XIPH", "T1", "T10"))),
    ("names", lambda t: MC.read_c3d_analogs(DATA / "mocap" / "markers_analogs.c3d", ["Gluteus"])),
    ("raw_v", lambda t: A.envelope(np.zeros(100), 2000.0)),
    ("rate_hz", lambda t: A.envelope(np.zeros((100, 7)), 100.0)),
    ("raw_v", lambda t: A.mvc_from_effort(np.ones((50, 7)), 2000.0)),
    ("notch_hz", lambda t: A.activation(np.zeros((100, 7)), 2000.0, np.ones(7), 0.5, notch_hz=55.0)),
]


@pytest.mark.parametrize("field, call", LIBRARY, ids=[f"library:{i + 1}" for i in range(len(LIBRARY))])
def test_bad_files_and_signals_are_refused_naming_the_field(field, call, tmp_path):
    with pytest.raises(InputError) as e:
        call(tmp_path)
    assert field in e.value.field or field in str(e.value), str(e.value)


def test_the_corpus_has_at_least_fifty_cases():
    assert len(list(_cli_cases())) + len(list(_file_cases())) + len(LIBRARY) >= 50

