"""experiments.records: atomic JSON writes, JSON-lines reads and the command line a record names."""

import json
import os

import numpy as np
import pytest

from experiments.records import command_line, read_jsonl, write_json


def test_write_json_round_trip_and_options(tmp_path):
    path = str(tmp_path / "a.json")
    write_json(path, {"b": 1, "a": [1.5, None]})
    assert json.loads(open(path).read()) == {"a": [1.5, None], "b": 1}
    assert open(path).read().index('"a"') < open(path).read().index('"b"')  # sorted keys by default
    write_json(path, {"x": np.float32(0.5)}, indent=1, default=float)
    assert json.loads(open(path).read()) == {"x": 0.5}


def test_write_json_failure_keeps_the_old_file(tmp_path):
    path = tmp_path / "a.json"
    write_json(str(path), {"kept": True})
    with pytest.raises(TypeError):
        write_json(str(path), {"bad": object()})
    assert json.loads(path.read_text()) == {"kept": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]  # no temporary file left


def test_read_jsonl_skips_blank_lines_and_a_missing_file(tmp_path):
    path = tmp_path / "m.jsonl"
    assert read_jsonl(str(path)) == []
    path.write_text('{"epoch": 1}\n\n{"epoch": 2}\n')
    assert read_jsonl(str(path)) == [{"epoch": 1}, {"epoch": 2}]


def test_write_json_into_a_missing_directory_raises_the_open_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing"):
        write_json(str(tmp_path / "missing" / "a.json"), {})


def test_command_line_names_the_command_from_the_repository_root():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    module_file = os.path.join(root, "benchmarks", "gmm_rot.py")  # what -m leaves in sys.argv[0]
    assert command_line([module_file, "--seeds=0", "--cond_flow_lr_decay=1,2,0.1"], "benchmarks.gmm_rot") == \
        "python -m benchmarks.gmm_rot --seeds=0 --cond_flow_lr_decay=1,2,0.1"
    assert command_line([module_file, "--grid=beta=1 2", "--out=a b"], None) == \
        "python benchmarks/gmm_rot.py '--grid=beta=1 2' '--out=a b'"  # a script by path; quoted
    assert command_line(["/elsewhere/tool.py", "--x=1"], None) == "python /elsewhere/tool.py --x=1"
    assert command_line(["x", "--a"], "pkg.__main__") == "python -m pkg --a"
