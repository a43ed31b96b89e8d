"""`spraystack order` CLI: --json contract, units, and one-line errors for bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stack.cli import main


def _write(tmp_path, obj, name="inst.json"):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return str(p)


def _instance(n=8, units="mm", home=None, seed=0):
    rng = np.random.default_rng(seed)
    segs = []
    for _ in range(n):
        s = rng.random(3) * 1000
        segs.append({"start": s.tolist(), "end": (s + rng.normal(size=3) * 200).tolist()})
    d = {"units": units, "segments": segs}
    if home is not None:
        d["home"] = home
    return d


def _run_json(capsys, path, *extra):
    rc = main(["order", path, "--json", *extra])
    out = capsys.readouterr().out
    assert rc == 0
    return json.loads(out)


@pytest.mark.parametrize("method", ["aco", "paper-aco", "exact", "greedy", "ga", "index"])
def test_json_contract(tmp_path, capsys, method):
    inst = _instance(7)
    res = _run_json(capsys, _write(tmp_path, inst), "--method", method, "--iterations", "5")
    keys = {"tour", "transition_length", "total_length", "method", "seconds", "stopped_by"}
    assert set(res) >= keys | {"iterations"}
    assert res["method"] == method
    iterative = method in ("aco", "paper-aco", "ga")
    assert res["stopped_by"] == ("iterations" if iterative else "complete")
    assert res["iterations"] == (5 if iterative else None)
    assert sorted(t["segment"] for t in res["tour"]) == list(range(7))
    assert all(isinstance(t["reversed"], bool) for t in res["tour"])
    # recompute the closing-tour air moves in the instance's units (mm)
    segs = inst["segments"]
    ends = []
    for t in res["tour"]:
        s, e = np.array(segs[t["segment"]]["start"]), np.array(segs[t["segment"]]["end"])
        ends.append((e, s) if t["reversed"] else (s, e))
    air = sum(np.linalg.norm(ends[(i + 1) % 7][0] - ends[i][1]) for i in range(7))
    seg_len = sum(np.linalg.norm(np.subtract(s["end"], s["start"])) for s in segs)
    assert res["transition_length"] == pytest.approx(air, rel=1e-9)
    assert res["total_length"] == pytest.approx(air + seg_len, rel=1e-9)


def test_units_and_home(tmp_path, capsys):
    mm = _instance(6, "mm", home=[500, 500, 1500])
    m = {
        "units": "m",
        "home": [0.5, 0.5, 1.5],
        "segments": [
            {k: (np.array(v) / 1000).tolist() for k, v in s.items()} for s in mm["segments"]
        ],
    }
    a = _run_json(capsys, _write(tmp_path, mm, "mm.json"), "--method", "exact")
    b = _run_json(capsys, _write(tmp_path, m, "m.json"), "--method", "exact")
    assert a["total_length"] == pytest.approx(1000 * b["total_length"], rel=1e-9)
    assert a["tour"] == b["tour"]


def test_convergence_png_and_text_output(tmp_path, capsys):
    png = tmp_path / "conv.png"
    rc = main(
        [
            "order",
            _write(tmp_path, _instance(6)),
            "--method",
            "paper-aco",
            "--convergence",
            str(png),
        ]
    )
    assert rc == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "total length" in out
    assert "stopped by:        iterations after 100 iterations" in out


def test_convergence_path_without_suffix_is_kept(tmp_path, capsys):
    target = tmp_path / "conv"
    rc = main(["order", _write(tmp_path, _instance(6)), "--convergence", str(target)])
    assert rc == 0
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # exactly that name, as PNG
    assert sorted(p.name for p in tmp_path.iterdir()) == ["conv", "inst.json"]


def test_same_seed_same_tour_from_the_cli(tmp_path, capsys):
    path = _write(tmp_path, _instance(30, seed=4))
    a = _run_json(capsys, path, "--seed", "7", "--iterations", "6", "--time-limit", "5")
    b = _run_json(capsys, path, "--seed", "7", "--iterations", "6", "--time-limit", "50")
    assert a["tour"] == b["tour"] and a["transition_length"] == b["transition_length"]
    assert a["stopped_by"] == b["stopped_by"] == "iterations"


BAD = {
    "empty": "",
    "malformed": "{not json",
    "not-object": "[1, 2]",
    "no-segments": {"units": "mm", "segments": []},
    "no-units": {"segments": [{"start": [0, 0, 0], "end": [1, 0, 0]}]},
    "bad-units": {"units": "furlong", "segments": [{"start": [0, 0, 0], "end": [1, 0, 0]}]},
    "nan": '{"units": "mm", "segments": [{"start": [NaN, 0, 0], "end": [1, 0, 0]}]}',
    "short": {"units": "mm", "segments": [{"start": [0, 0], "end": [1, 0, 0]}]},
    "string": {"units": "mm", "segments": [{"start": ["a", 0, 0], "end": [1, 0, 0]}]},
    "zero-length": {"units": "mm", "segments": [{"start": [1, 2, 3], "end": [1, 2, 3]}]},
    "duplicate": {
        "units": "mm",
        "segments": [
            {"start": [0, 0, 0], "end": [1, 0, 0]},
            {"start": [1, 0, 0], "end": [0, 0, 0]},
        ],
    },
    "bad-home": {
        "units": "mm",
        "home": [0, 0],
        "segments": [{"start": [0, 0, 0], "end": [1, 0, 0]}],
    },
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_instances_exit_2_with_one_line(tmp_path, capsys, case):
    rc = main(["order", _write(tmp_path, BAD[case])])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("spraystack order: error:")


@pytest.mark.parametrize(
    "extra",
    [
        ["--time-limit", "0"],
        ["--time-limit", "-1"],
        ["--iterations", "0"],
        ["--convergence", "x.txt"],
        ["--method", "lkh"],
        ["--method", "exact", "--convergence", "x.png"],
    ],
)
def test_bad_options_exit_2(tmp_path, capsys, extra, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "elkai", None)  # lkh: the optional package is missing
    rc = main(["order", _write(tmp_path, _instance(4)), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1


def test_missing_file(tmp_path, capsys):
    assert main(["order", str(tmp_path / "nope.json")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_exact_too_large_is_one_line(tmp_path, capsys):
    rc = main(["order", _write(tmp_path, _instance(20)), "--method", "exact"])
    assert rc == 2 and "at most" in capsys.readouterr().err
