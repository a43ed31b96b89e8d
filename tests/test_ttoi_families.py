"""The issue-22 benchmark families (stack.ttoi.families): seeded, the shape each promises,
valid instances, and the stored file form."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ttoi_helpers import raster_patch

from stack.errors import ConfigError
from stack.ttoi import families as fam
from stack.ttoi.instances import instance_json, multipatch
from stack.ttoi.solvers import Problem


def _chords(ss):
    return np.linalg.norm(ss.ends - ss.starts, axis=1)


@pytest.mark.parametrize("name", sorted(fam.GENERATORS))
def test_generators_are_seeded_exact_in_count_and_make_valid_instances(name):
    gen = fam.GENERATORS[name]
    a, b, c = gen(300, seed=4), gen(300, seed=4), gen(300, seed=5)
    assert np.array_equal(a.starts, b.starts) and np.array_equal(a.ends, b.ends)
    assert not np.array_equal(a.starts, c.starts)
    assert a.n == 300 and a.family == name and len(a.group) == 300
    assert np.all(np.isfinite(a.starts)) and np.all(np.isfinite(a.ends))
    inst = a.instance()  # rejects zero-length and duplicate segments
    assert inst.n_segments == 300
    C = a.cost_matrix(inst)
    assert C.shape == (600, 600) and np.allclose(C, C.T)
    for n in (1, 2, 7):
        assert gen(n, seed=1).n == n
    with pytest.raises(ConfigError):
        gen(0)


def test_uniform_segments_fill_the_box_with_the_stated_lengths():
    ss = fam.uniform(2000, seed=1, box=(2.0, 1.5, 1.0))
    mid = 0.5 * (ss.starts + ss.ends)
    assert np.all(mid >= 0) and np.all(mid <= [2.0, 1.5, 1.0])
    L = _chords(ss)
    assert L.min() >= 0.05 - 1e-12 and L.max() <= 0.5 + 1e-12
    d = (ss.ends - ss.starts) / L[:, None]
    assert np.abs(d.mean(axis=0)).max() < 0.1  # no preferred direction
    assert len(np.unique(ss.group)) == 2000


def test_clusters_differ_in_size_by_orders_of_magnitude():
    ss = fam.clustered(2000, seed=1)
    sizes = np.bincount(ss.group)
    assert sizes.sum() == 2000 and sizes.min() >= 1
    assert sizes.max() >= 30 * sizes.min() and len(sizes) >= 10
    spread = [
        np.ptp(0.5 * (ss.starts + ss.ends)[ss.group == g], axis=0).max()
        for g in np.flatnonzero(sizes >= 5)
    ]
    assert max(spread) > 10 * min(spread)


def test_rasters_are_long_thin_strips_of_parallel_strokes():
    ss = fam.rasters(1000, seed=2)
    L = _chords(ss)
    assert np.all((L >= 1.0 - 1e-9) | (L <= 0.2 + 1e-9))  # along (1-4 m) or across
    assert (L >= 1.0).any() and (L <= 0.2).any()
    for g in np.unique(ss.group):
        d = ss.ends[ss.group == g] - ss.starts[ss.group == g]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        assert np.allclose(np.abs(d @ d[0]), 1.0)  # parallel (either way stored)
        mid = 0.5 * (ss.starts + ss.ends)[ss.group == g]
        width, length = np.ptp(mid, axis=0).max(), L[ss.group == g][0]
        if length >= 1.0:  # run along: a few long strokes close together
            assert width < 0.25 * length
        elif len(mid) >= 10:  # rastered across: a row far longer than a stroke
            assert width > 2.0 * length


def test_multiscale_mixes_millimetre_and_metre_patches():
    ss = fam.multiscale(1000, seed=1)
    L = _chords(ss)
    assert L.min() < 0.01 and L.max() > 0.5
    per_patch = np.array([L[ss.group == g].max() for g in np.unique(ss.group)])
    assert per_patch.max() / per_patch.min() > 100


def _stroke_sets():
    sets = []
    for k, (w, m) in enumerate(((0.4, 5), (1.2, 8), (0.1, 2))):
        strokes = raster_patch([0.0, 0.0, 0.1 * k], w, 0.3, m, patch=k)
        sets.append(fam.StrokeSet.from_strokes(f"part{k}", strokes))
    return sets


def test_corpus_skid_lays_copies_out_apart_with_a_home():
    sets = _stroke_sets()
    ss = fam.corpus_skid(sets, 101, seed=3)
    assert ss.n == 101 and ss.home is not None and ss.lengths is not None
    assert np.allclose(np.linalg.norm(ss.start_axes, axis=1), 1.0)
    boxes = []
    for g in np.unique(ss.group):
        pts = np.vstack([ss.starts[ss.group == g], ss.ends[ss.group == g]])
        boxes.append((pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)))
    for i, (lo, hi) in enumerate(boxes):  # no two copies overlap on the skid
        for lo2, hi2 in boxes[i + 1 :]:
            assert np.any(hi < lo2 - 0.29) or np.any(hi2 < lo - 0.29)
    inst = ss.instance()
    assert inst.home is not None
    P = Problem.build(inst, ss.cost_matrix(inst))
    assert P.n == 102  # home pseudo-segment
    assert fam.corpus_skid(sets, 101, seed=3).starts.tolist() == ss.starts.tolist()
    with pytest.raises(ConfigError):
        fam.corpus_skid([], 10)


def test_stroke_set_json_round_trip():
    s = _stroke_sets()[1]
    t = fam.StrokeSet.from_json(json.loads(json.dumps(s.to_json())))
    assert t.name == s.name and np.allclose(t.starts, s.starts, atol=1e-7)
    assert np.allclose(t.lengths, s.lengths, atol=1e-7)


@pytest.mark.parametrize("kind", ["euclid", "air", "matrix"])
def test_segment_set_file_round_trip(tmp_path, kind):
    if kind == "euclid":
        ss = fam.multiscale(60, seed=2)
    else:
        ss = fam.corpus_skid(_stroke_sets(), 30, seed=1)
    if kind == "matrix":
        inst = ss.instance()
        M = ss.cost_matrix(inst) * 1.5
        ss = fam.SegmentSet(**{**ss.__dict__, "matrix": M})
    path = tmp_path / "x.json"
    path.write_text(json.dumps(fam.segment_set_json(ss)))
    back = fam.load_segment_set(path)
    assert back.family == ss.family and back.n == ss.n
    assert np.allclose(back.starts, ss.starts, atol=1e-7)
    C0, C1 = ss.cost_matrix(), back.cost_matrix()
    assert np.allclose(C0, C1, atol=1e-6)


def test_reads_the_multipatch_files_of_issue_15(tmp_path):
    mp = multipatch(40, seed=2)
    path = tmp_path / "mp.json"
    path.write_text(json.dumps(instance_json(mp)))
    ss = fam.load_segment_set(path)
    assert ss.family == "multipatch" and ss.seed == 2
    assert np.allclose(ss.starts, mp.starts, atol=1e-5)  # mm, 0.01 mm in the file
    assert np.array_equal(ss.group, mp.patch)


def test_bad_file_is_one_clear_error(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{"units": "mm"}')
    with pytest.raises(ConfigError, match="bad.json: not a TTOI benchmark instance"):
        fam.load_segment_set(path)
