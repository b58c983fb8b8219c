"""The device last step of select_grasp (grasp_device) against the host's (grasp.allowed_score, peaks, points_at):
the same allowed map, pixels, order, scores and points; and the lazy maps (grasp_maps.Maps) against the dict."""
import copy
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import bool_maps, paint, rectangles
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import wrinkle_jax as wj
from wrinkle_jax._src import grasp as _grasp
from wrinkle_jax._src.grasp_device import candidates_of, device_pick, runs_on_device
from wrinkle_jax._src.grasp_maps import BatchHost, Deferred, Maps, OnDevice

SHAPES = [(7, 9), (12, 10), (16, 21)]  # few shapes: each (shape, option) set compiles once


SPECIAL = {-1: np.nan, -2: np.inf, -3: -np.inf}


@st.composite
def cases(draw):
    """Frames of drawn arrays (so a failure shrinks): scores from a few levels (equal maxima planted) or many,
    NaN / inf / -inf among them, float32 or float64; masks drawn sparse, dense or per pixel plus painted
    blobs (erosion keeps their inside); holes in the validity; points distinct at every pixel."""
    n = draw(st.integers(1, 3))
    h, w = draw(st.sampled_from(SHAPES))
    stride = draw(st.integers(1, 4))
    hs, ws = -(-h // stride), -(-w // stride)
    levels = draw(st.sampled_from([2, 3, 50]))
    codes = draw(hnp.arrays(np.int8, (n, hs, ws), elements=st.integers(-3, levels - 1)))
    score = codes.astype(draw(st.sampled_from([np.float32, np.float64])))
    for code, value in SPECIAL.items():
        score[codes == code] = value
    mask = draw(bool_maps((n, h, w), sparse=draw(st.sampled_from([None, True, False]))))
    mask |= paint((h, w), draw(rectangles((h, w), max_count=2)))
    for f in range(n):
        if not mask[f].any():
            mask[f, draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1))] = True  # never empty (the caller's check)
    valid = draw(bool_maps((n, h, w), sparse=draw(st.sampled_from([None, False]))))
    valid[:, 0, 0] = True  # the box median always finds a point (check_depth rejects an all-hole frame)
    points = np.arange(n * h * w * 3, dtype=np.float32).reshape(n, h, w, 3) / 7
    opts = dict(stride=stride, margin=draw(st.integers(0, 4)), top_k=draw(st.integers(1, 6)),
                nms_radius=draw(st.integers(0, 5)))
    return score, mask, valid, points, opts


def host_last_step(score, mask, valid, points, *, stride, margin, top_k, nms_radius, zero_score=False):
    """The NumPy path's allowed map and candidates (or the error message)."""
    full = _grasp.allowed_score(np.asarray(score, np.float64), mask=mask, stride=stride, margin=margin)
    try:
        return full, _grasp._pick(full, points, valid, top_k=top_k, nms_radius=nms_radius, zero_score=zero_score)
    except ValueError as e:
        return full, str(e)


def device_last_step(score, mask, valid, points, *, zero_score=False, **opts):
    full, picked = device_pick(score, mask, valid, jnp.asarray(points), **opts)
    out = []
    for f, p in enumerate(picked):
        try:
            out.append(candidates_of(p, points[f] if np.ndim(mask) == 3 else points,
                                     valid[f] if np.ndim(mask) == 3 else valid, zero_score=zero_score))
        except ValueError as e:
            out.append(str(e))
    return np.asarray(full), out


@settings(max_examples=min(60, 2 * settings.default.max_examples))
@given(cases())
def test_device_last_step_is_the_hosts(case):
    score, mask, valid, points, opts = case
    full, got = device_last_step(score, mask, valid, points, **opts)
    assert len(got) == len(score)
    for f in range(len(score)):
        want_full, want = host_last_step(score[f], mask[f], valid[f], points[f], **opts)
        np.testing.assert_array_equal(full[f], want_full)
        assert got[f] == want  # pixels, order, scores, points (a hole's box median included), or the error
    one_full, one = device_last_step(score[0], mask[0], valid[0], points[0], **opts)  # a single frame
    np.testing.assert_array_equal(one_full, full[0])
    assert one == [got[0]]


def test_ties_go_to_the_first_pixel_in_row_major_order():
    score = np.zeros((1, 6, 8), np.float32)
    score[0, [1, 1, 4], [6, 2, 0]] = 5.0  # three equal maxima; (1, 2) comes first
    mask = np.ones((1, 6, 8), bool)
    valid = np.ones((1, 6, 8), bool)
    points = np.arange(6 * 8 * 3, dtype=np.float32).reshape(1, 6, 8, 3)
    opts = dict(stride=1, margin=0, top_k=3, nms_radius=1)
    _, (got,) = device_last_step(score, mask, valid, points, **opts)
    assert [c.pixel for c in got] == [(1, 2), (1, 6), (4, 0)]
    assert got == host_last_step(score[0], mask[0], valid[0], points[0], **opts)[1]


def test_zero_score_and_no_candidate():
    score = np.full((5, 5), np.nan, np.float32)
    mask, valid, points = np.ones((5, 5), bool), np.ones((5, 5), bool), np.zeros((5, 5, 3), np.float32)
    opts = dict(stride=1, margin=0, top_k=2, nms_radius=1)
    _, (err,) = device_last_step(score, mask, valid, points, **opts)
    assert err == _grasp.NO_CANDIDATE_MESSAGE
    score[2, 3] = 0.5
    _, (got,) = device_last_step(score, mask, valid, points, zero_score=True, **opts)
    assert [(c.pixel, c.score) for c in got] == [((2, 3), 0.0)]


def test_runs_on_device_only_where_exact():
    assert runs_on_device(jnp.zeros(3)) and runs_on_device(np.zeros(3, np.float32))
    # float64 NumPy is exact on the device only where JAX keeps float64 (the suite enables x64).
    assert runs_on_device(np.zeros(3)) == jax.config.jax_enable_x64


# Lazy maps.

def _maps():
    dev = jnp.arange(24, dtype=jnp.float32).reshape(2, 3, 4)
    calls = []
    entries = {"mask": np.ones((3, 4), bool), "depth": Deferred(lambda: calls.append(1) or np.full((3, 4), 2.0)),
               "cue": OnDevice(None, 1, np.dtype(np.float64), batch=BatchHost({"cue": dev}), name="cue"),
               "score": OnDevice(dev[0])}
    return Maps(entries), dev, calls


def test_maps_read_as_the_dict():
    maps, dev, calls = _maps()
    assert list(maps) == ["mask", "depth", "cue", "score"] and len(maps) == 4 and "cue" in maps and "x" not in maps
    assert not maps.fetched and not calls  # keys and `in` fetch nothing
    cue = maps["cue"]
    assert maps.fetched and calls == [1]  # one read fetches every pending map, once
    assert type(cue) is np.ndarray and cue.dtype == np.float64 and cue.flags.writeable
    np.testing.assert_array_equal(cue, np.asarray(dev[1]))
    assert maps["score"].dtype == np.float32 and maps["cue"] is cue
    d = dict(maps)
    assert list(d) == list(maps) and all(d[k] is maps[k] for k in d)
    assert [k for k, _ in maps.items()] == list(maps.keys()) and len(list(maps.values())) == 4
    with pytest.raises(TypeError):
        maps["cue"] = cue  # read-only
    with pytest.raises(KeyError):
        maps["nope"]


def test_maps_pickle_and_copy_as_their_arrays():
    maps, dev, _ = _maps()
    for back in (pickle.loads(pickle.dumps(maps)), copy.deepcopy(maps)):
        assert isinstance(back, Maps) and back.fetched and list(back) == list(maps)
        for k in maps:
            np.testing.assert_array_equal(back[k], maps[k])
            assert back[k].dtype == maps[k].dtype


def _host_path(depth, rgb, intr, backend, strategy, placement="numpy", **kw):
    """The eager path select_grasp took before the lazy maps: the strategy's maps fetched, the last step on the
    host (grasp.grasp_result), the maps a dict; placement: where "warp" runs its kernels."""
    from wrinkle_jax._src.frame import make_frame
    from wrinkle_jax._src.strategies import REGISTRY

    frame = make_frame(depth, intrinsics=intr)
    options = dict(window=9, bins=64, voting="hard", joint=True, stride=kw.get("stride", 1), polar_cap=None,
                   normal_method="gradient", normal_window=9, weights=None, reach=0.03, pinch_height=0.03,
                   concavity_sigma=None,
                   concavity_scale=_grasp.DEFAULT_CONCAVITY_SCALE, continuity=None)
    ctx = _grasp.grasp_context(frame, rgb, None, backend, options, placement)
    return _grasp.grasp_result(ctx, REGISTRY[strategy](ctx), strategy=strategy, top_k=5, nms_radius=9, margin=3)


CUES = {"wrinkledness", "graspability", "convexity", "volume", "curvature", "pinch"}


# held: the strategy's maps a lazy result leaves on the device (grasp_maps.OnDevice) until read: the JAX arrays
# it made; Warp on its CPU (placement "numpy") makes NumPy ones. Graspability's height, volume and rescaling run
# in JAX on every backend, so all its maps stay there.
@pytest.mark.parametrize("backend,strategy,kw,placement,held", [
    ("jax", "graspability", {}, "numpy", CUES), ("warp", "wrinkledness", dict(stride=2), "numpy", set()),
    ("jax", "highest", {}, "numpy", set()), ("warp", "centroid", {}, "numpy", set()),
    ("warp", "wrinkledness", {}, "jax", {"wrinkledness"}),
    ("warp", "graspability", {}, "numpy", CUES), ("warp", "graspability", dict(stride=2), "jax", CUES)])
def test_select_grasp_lazy_maps_equal_the_eager_paths(backend, strategy, kw, placement, held):
    sc = wj.sample_scene("default", seed=0, shape=(48, 64))
    call = dict(intrinsics=sc.intrinsics, window=9, strategy=strategy, nms_radius=9, **kw)
    want = _host_path(sc.depth, sc.rgb, sc.intrinsics, backend, strategy, placement, **kw)
    assert isinstance(want.maps, dict)
    got = wj.select_grasp(sc.depth, rgb=sc.rgb, backend=backend, _warp_placement=placement, **call)
    assert isinstance(got.maps, Maps) and list(got.maps) == list(want.maps) and "score" in got.maps
    if strategy != "centroid":  # (centroid's score is made on the host: nothing waits on the device)
        assert not got.maps.fetched  # nothing fetched before a user reads a map
    assert {k for k, e in got.maps._entries.items() if isinstance(e, OnDevice)} - {"score"} == held
    assert got.to_dict() == want.to_dict()
    back = pickle.loads(pickle.dumps(got))
    for k, m in want.maps.items():
        assert type(got.maps[k]) is np.ndarray and got.maps[k].dtype == m.dtype, k
        np.testing.assert_array_equal(got.maps[k], m, err_msg=k)
        np.testing.assert_array_equal(back.maps[k], m, err_msg=k)


@pytest.mark.parametrize("backend,strategy,kw", [("jax", "graspability", {}), ("warp", "wrinkledness", dict(stride=2)),
                                                 ("jax", "highest", dict(top_k=3)), ("warp", "graspability", {})])
def test_a_batchs_lazy_maps_and_candidates_are_the_host_last_step_of_its_maps(backend, strategy, kw):
    """(The batch against the single frame, maps and all: test_select_grasp_batch.py, under XLA's default flags,
    where the batched programs give the single frame's bits.)"""
    scs = [wj.sample_scene("default", seed=s, shape=(48, 64)) for s in (0, 1, 2)]
    call = dict(intrinsics=scs[0].intrinsics, window=9, strategy=strategy, nms_radius=9, **kw)
    res = wj.select_grasp(np.stack([s.depth for s in scs]), rgb=np.stack([s.rgb for s in scs]), backend=backend,
                          **call)
    for got in res:
        assert isinstance(got.maps, Maps) and not got.maps.fetched
        m = dict(got.maps)
        raw = np.where(np.isfinite(m["depth"]), m["height"], np.nan) if strategy == "highest" else m[strategy]
        full = _grasp.allowed_score(raw, mask=m["mask"], stride=kw.get("stride", 1), margin=3)
        np.testing.assert_array_equal(m["score"], full)
        assert m["score"].dtype == (np.float32 if strategy == "highest" else np.float64)
        assert all(a.dtype == np.float64 for k, a in m.items() if k not in ("mask", "height", "depth", "score"))
        assert [c.pixel for c in got.candidates] == _grasp.peaks(full, top_k=kw.get("top_k", 5), nms_radius=9)
        assert [c.score for c in got.candidates] == [float(full[c.pixel]) for c in got.candidates]


def test_a_batchs_frames_fetch_their_device_maps_in_one_transfer():
    """Every result of a batched group reads its device maps from one BatchHost: the first read of any
    frame's maps fetches the group's, and each frame then converts only its own slice."""
    from wrinkle_jax._src.grasp_maps import BatchHost

    scs = [wj.sample_scene("default", seed=s, shape=(48, 64)) for s in (0, 1, 2)]
    res = wj.select_grasp(np.stack([s.depth for s in scs]), rgb=np.stack([s.rgb for s in scs]),
                          intrinsics=scs[0].intrinsics, window=9, backend="jax")
    hosts = {id(e.batch): e.batch for r in res for e in r.maps._entries.values() if isinstance(e, OnDevice)}
    assert len(hosts) == 1 and isinstance(next(iter(hosts.values())), BatchHost)
    host = next(iter(hosts.values()))
    assert not host.fetched and all(e.array is None for r in res for e in r.maps._entries.values()
                                    if isinstance(e, OnDevice))  # only the BatchHost holds the device arrays
    one = res[1].maps["graspability"]
    assert host.fetched and res[1].maps.fetched and not res[0].maps.fetched
    np.testing.assert_array_equal(one, np.asarray(host.get("graspability")[1], dtype=np.float64))
    for j, r in enumerate(res):
        np.testing.assert_array_equal(r.maps["score"], host.get("score")[j])
