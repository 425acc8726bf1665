"""The motion performance map: its values against a direct per-voxel computation, its
symmetry, the poses it must rank, queries, the cache and the ``bimanual map`` command."""

import zipfile

import numpy as np
import pytest
from meshcat_html import meshcat_paths
from scipy.spatial.transform import Rotation

from bimanual.cli import main
from bimanual.core import kinematics as K
from bimanual.core import performance_map as PM
from bimanual.errors import BimanualError

# A coarse map: 0.2 m grid (648 positions), the default 26 x 8 orientations, 16 q7.
COARSE = PM.MapParams(resolution=0.2, num_q7=16)
# A tiny one for the cache and CLI tests: 0.3 m grid, 6 directions x 4 rotations, 8 q7.
TINY = PM.MapParams(resolution=0.3, num_directions=6, num_rotations=4, num_q7=8)


@pytest.fixture(scope="module")
def coarse():
    return PM.build_map(COARSE, workers=1)


@pytest.fixture(scope="module")
def tiny():
    return PM.build_map(TINY, workers=1)


def pose(p, z, x):
    """X_BaseTcp with TCP z axis along z, x axis along x (made orthogonal to z), at p."""
    z = np.asarray(z, float) / np.linalg.norm(z)
    x = np.asarray(x, float)
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, 0], X[:3, 1], X[:3, 2], X[:3, 3] = x, np.cross(z, x), z, p
    return X


def voxel_values(pmap, X):
    i = pmap.voxel_index(X)[:3]
    return pmap.scores[i], pmap.m[i], pmap.eta[i], pmap.l[i]


# -- parameters and orientation sets ------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"resolution": 0.0},
        {"resolution": -0.1},
        {"resolution": float("nan")},
        {"num_directions": 7},
        {"direction_set": "icosahedron"},
        {"num_rotations": 0},
        {"swivel_bins": 65},
        {"joint_limit_k": -1.0},
        {"lower": (0.0, 0.0, 0.0), "upper": (-1.0, 1.0, 1.0)},
        {"resolution": 0.001},  # too many voxels
    ],
)
def test_bad_parameters_raise_a_bimanual_error(kwargs):
    with pytest.raises(BimanualError):
        PM.MapParams(**kwargs)


def test_orientation_sets():
    cube = PM.sphere_directions("cube", 26)
    assert cube.shape == (26, 3)
    np.testing.assert_allclose(np.linalg.norm(cube, axis=1), 1.0)
    assert len({tuple(np.round(d, 9)) for d in cube}) == 26
    for axis in np.vstack((np.eye(3), -np.eye(3))):
        assert np.any(np.all(np.isclose(cube, axis), axis=1))
    # Fibonacci: unit vectors, near-uniform (no two closer than 0.5 of the mean spacing).
    fib = PM.sphere_directions("fibonacci", 100)
    np.testing.assert_allclose(np.linalg.norm(fib, axis=1), 1.0)
    cos = fib @ fib.T - 2.0 * np.eye(100)
    min_angle = np.arccos(cos.max())
    assert min_angle > 0.5 * np.sqrt(4.0 * np.pi / 100)
    # The voxel orientations are rotations with z axis d, rotation angle phi about it.
    angles = 2.0 * np.pi * np.arange(8) / 8
    R = PM.orientation_matrices(cube, angles)
    np.testing.assert_allclose(
        np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R[..., 2], np.broadcast_to(cube[:, None], (26, 8, 3)), atol=1e-12)
    x0, y0 = PM.direction_frames(cube)
    phi = np.arctan2(np.sum(R[..., 0] * y0[:, None], -1), np.sum(R[..., 0] * x0[:, None], -1))
    np.testing.assert_allclose(np.cos(phi - angles), 1.0)


def test_grid_is_anchored_at_the_origin():
    for res in (0.1, 0.2, 0.15):
        params = PM.MapParams(resolution=res)
        g = PM.grid_positions(params)
        assert g.shape == (int(np.prod(params.grid_shape)), 3)
        assert np.all(g >= np.array(params.lower) - 1e-9)
        assert np.all(g <= np.array(params.upper) + 1e-9)
        np.testing.assert_allclose(g / res, np.round(g / res), atol=1e-9)
        assert np.any(np.all(np.isclose(g, 0.0), axis=1))
    assert PM.MapParams().grid_shape == (19, 19, 16)


# -- the built map ------------------------------------------------------------------------


def test_scores_are_normalised_products(coarse):
    s = coarse.scores
    assert s.shape == (648, 26, 8)
    assert np.all((s >= 0.0) & (s <= 1.0))
    assert np.all(s[~coarse.reachable] == 0.0)
    assert 0.2 < coarse.reachable.mean() < 0.6
    r = coarse.reachable
    np.testing.assert_allclose(
        coarse.normalizers, [coarse.m[r].max(), coarse.eta[r].max(), coarse.l[r].max()]
    )
    expected = (
        coarse.m / coarse.normalizers[0] * coarse.eta / coarse.normalizers[1] * coarse.l
    ) / coarse.normalizers[2]
    np.testing.assert_allclose(s, np.where(r, expected, 0.0), atol=1e-15)
    # Positions beyond the TCP's reach from the shoulder are never reachable.
    far = np.linalg.norm(coarse.positions - PM.SHOULDER, axis=1) > PM.REACH_TCP
    assert far.any() and not coarse.reachable[far].any()


def test_voxels_match_a_direct_computation(coarse):
    """Per voxel, without batching: all IK branches at every q7 sample, np.median of m and
    l over the feasible ones, and the number of distinct 10-degree swivel bins."""
    rng = np.random.default_rng(7)
    reachable = np.argwhere(coarse.reachable)
    within = np.argwhere(
        ~coarse.reachable
        & (np.linalg.norm(coarse.positions - PM.SHOULDER, axis=1) < 0.7)[:, None, None]
    )
    picks = np.vstack(
        (reachable[rng.choice(len(reachable), 12)], within[rng.choice(len(within), 3)])
    )
    width = 2.0 * np.pi / COARSE.swivel_bins
    for p, d, r in picks:
        X = coarse.pose(p, d, r)
        q = K.inverse_kinematics(X, K.sample_q7(COARSE.num_q7)[:, None]).reshape(-1, 7)
        q = q[~np.isnan(q[:, 0])]
        if len(q) == 0:
            assert not coarse.reachable[p, d, r] and coarse.scores[p, d, r] == 0.0
            continue
        assert coarse.reachable[p, d, r]
        assert np.all(K.joint_limit_distance(q) > 0.0)
        np.testing.assert_allclose(coarse.m[p, d, r], np.median(K.manipulability(q)), rtol=1e-9)
        np.testing.assert_allclose(coarse.l[p, d, r], np.median(K.joint_limit_factor(q)), rtol=1e-9)
        swivel = K.swivel_angle(q)
        bins = {int(b) for b in np.floor((swivel[np.isfinite(swivel)] + np.pi) / width)}
        assert coarse.eta[p, d, r] == len(bins)


def test_map_is_mirror_symmetric(coarse):
    """Mirroring the arm in its x-z plane (q1, q3, q5, q7 negated; all limits symmetric)
    maps the TCP pose X to S X Rz(pi/2) S, S = diag(1, -1, 1) (the hand's -45 deg yaw
    gives the quarter turn): voxel (p, d, r) to (S p, S d, (3R/4 - r) mod R)."""
    P, D, R = coarse.shape
    S = np.diag([1.0, -1.0, 1.0])
    X = np.tile(np.eye(4), (P, 1, 1))
    X[:, :3, 3] = coarse.positions @ S
    mp, _, _, inside = coarse.voxel_index(X)
    assert inside.all()
    md = np.argmax((coarse.directions @ S) @ coarse.directions.T, axis=1)
    mr = (3 * R // 4 - np.arange(R)) % R
    mirrored = coarse.scores[mp][:, md][:, :, mr]
    np.testing.assert_allclose(mirrored, coarse.scores, atol=1e-12)
    assert np.array_equal(coarse.eta[mp][:, md][:, :, mr], coarse.eta)
    assert coarse.scores.max() > 0.1  # not trivially symmetric


def test_pose_beyond_reach_scores_zero(coarse):
    outside = pose([1.5, 0.0, 0.3], [1, 0, 0], [0, 0, 1])  # off the grid
    corner = pose([0.8, 0.8, 1.2], [1, 0, 0], [0, 0, 1])  # on the grid, 1.2 m from the shoulder
    assert np.linalg.norm(corner[:3, 3] - PM.SHOULDER) > PM.REACH_TCP
    nan = np.full((4, 4), np.nan)
    np.testing.assert_array_equal(coarse.score(np.stack((outside, corner, nan))), 0.0)
    assert not coarse.voxel_index(outside)[3]


def test_stretched_arm_scores_below_a_comfortable_pose(coarse):
    # TCP pointing up at 0.89 m from the shoulder (the reach is 0.947 m): nearly stretched.
    stretched = pose([0.2, 0.0, 1.2], [0, 0, 1], [1, 0, 0])
    # TCP pointing down at 0.4 m in front of the base, near Q_READY's (0.31, 0, 0.49).
    comfy = pose([0.4, 0.0, 0.4], [0, 0, -1], [1, 0, 0])
    s_str, m_str, _, _ = voxel_values(coarse, stretched)
    s_com, m_com, _, _ = voxel_values(coarse, comfy)
    assert 0.0 < s_str < 0.2 * s_com
    assert m_str < 0.5 * m_com
    # Independently: the most dexterous IK solution of the stretched pose is closer to
    # a singularity.
    q_str, ok_str = K.best_ik(stretched)
    q_com, ok_com = K.best_ik(comfy)
    assert ok_str and ok_com
    assert K.min_singular_value(q_str) < 0.5 * K.min_singular_value(q_com)


def test_pose_near_joint_limits_scores_below_mid_range(coarse):
    """Same position and approach (TCP down at (0.4, 0.4, 0) m), the hand turned by 180
    deg about its axis: the turned one needs joints near their limits. Its m and eta are
    not lower, so its lower score comes from the joint-limit factor."""
    mid = pose([0.4, 0.4, 0.0], [0, 0, -1], [0, 1, 0])
    near = pose([0.4, 0.4, 0.0], [0, 0, -1], [0, -1, 0])
    s_mid, m_mid, eta_mid, l_mid = voxel_values(coarse, mid)
    s_near, m_near, eta_near, l_near = voxel_values(coarse, near)
    assert s_near < 0.5 * s_mid
    assert l_near < 0.25 * l_mid
    assert m_near >= m_mid and eta_near >= eta_mid
    # Independently: over all IK solutions, the median distance to the nearest joint
    # limit is smaller for the turned hand.
    q7 = K.sample_q7(64)[:, None]

    def median_limit_distance(X):
        q = K.inverse_kinematics(X, q7).reshape(-1, 7)
        return np.median(K.joint_limit_distance(q[~np.isnan(q[:, 0])]))

    assert median_limit_distance(near) < 0.75 * median_limit_distance(mid)


# -- queries ------------------------------------------------------------------------------


def test_voxel_poses_round_trip_and_nearest_voxel(coarse):
    rng = np.random.default_rng(3)
    P, D, R = coarse.shape
    idx = np.stack((rng.integers(0, P, 200), rng.integers(0, D, 200), rng.integers(0, R, 200)))
    X = coarse.pose(*idx)
    p, d, r, inside = coarse.voxel_index(X)
    assert inside.all()
    np.testing.assert_array_equal(np.stack((p, d, r)), idx)
    np.testing.assert_array_equal(coarse.score(X), coarse.scores[tuple(idx)])
    # Perturbed by less than half the spacings (position 0.2 m, directions >= 35 deg
    # apart, rotations 45 deg apart), each pose keeps its voxel.
    Y = X.copy()
    Y[:, :3, 3] += rng.uniform(-0.09, 0.09, (200, 3))
    axis = rng.normal(size=(200, 3))
    axis *= np.deg2rad(8.0) / np.linalg.norm(axis, axis=1, keepdims=True)
    Rp = Rotation.from_rotvec(axis).as_matrix()  # 8 deg about random axes
    Y[:, :3, :3] = Rp @ X[:, :3, :3]
    np.testing.assert_array_equal(np.stack(coarse.voxel_index(Y)[:3]), idx)


def test_score_world_uses_the_base_pose(coarse):
    rng = np.random.default_rng(4)
    X = coarse.pose(rng.integers(0, 648, 50), rng.integers(0, 26, 50), rng.integers(0, 8, 50))
    c, s = np.cos(0.3), np.sin(0.3)
    X_WBase = np.array([[c, -s, 0, 0.1], [s, c, 0, 0.35], [0, 0, 1, 0.02], [0, 0, 0, 1.0]])
    np.testing.assert_allclose(coarse.score_world(X_WBase @ X, X_WBase), coarse.score(X))
    from pydrake.math import RigidTransform

    np.testing.assert_allclose(
        coarse.score_world(X_WBase @ X, RigidTransform(X_WBase)), coarse.score(X)
    )


def test_best_in_region_and_per_position(coarse):
    lo, hi = np.array([0.2, -0.4, 0.0]), np.array([0.6, 0.4, 0.4])
    best = coarse.best_in_region(lo, hi, k=25)
    assert len(best.score) == 25
    assert np.all(np.diff(best.score) <= 0.0)
    in_box = np.all((coarse.positions >= lo - 1e-9) & (coarse.positions <= hi + 1e-9), axis=1)
    brute = np.sort(coarse.scores[in_box].ravel())[::-1][:25]
    np.testing.assert_allclose(best.score, brute)
    p = best.X_BaseTcp[:, :3, 3]
    assert np.all((p >= lo - 1e-9) & (p <= hi + 1e-9))
    np.testing.assert_allclose(coarse.score(best.X_BaseTcp), best.score)
    np.testing.assert_allclose(coarse.scores[tuple(best.index.T)], best.score)
    # A box with no reachable voxel returns none; a bad box raises.
    assert len(coarse.best_in_region([0.8, 0.8, 1.2], [0.8, 0.8, 1.2], k=5).score) == 0
    with pytest.raises(ValueError):
        coarse.best_in_region(hi, lo, k=3)

    per = coarse.best_orientation_per_position()
    np.testing.assert_allclose(per.score, coarse.scores.max(axis=(1, 2)))
    np.testing.assert_allclose(
        coarse.scores[np.arange(648), per.direction_index, per.rotation_index], per.score
    )


# -- build, storage, cache ----------------------------------------------------------------


def test_workers_and_chunks_do_not_change_the_map(tiny):
    calls = []
    pooled = PM.build_map(TINY, workers=2, chunk_positions=5, progress=lambda *a: calls.append(a))
    assert pooled.equals(tiny)
    P = tiny.shape[0]
    assert calls[-1] == (P, P)
    assert all(a[0] <= b[0] for a, b in zip(calls, calls[1:], strict=False))


def test_saved_map_loads_equal(tiny, tmp_path):
    path = tiny.save(tmp_path / "map.npz")
    loaded = PM.PerformanceMap.load(path, expect_params=TINY)
    assert loaded.equals(tiny)
    X = tiny.pose(np.arange(50), 0, 1)
    np.testing.assert_array_equal(loaded.score(X), tiny.score(X))
    with zipfile.ZipFile(path) as z:
        assert {"score.npy", "params_json.npy", "model_hash.npy"} <= set(z.namelist())


def test_load_or_build_caches_under_xdg_cache_home(tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert PM.default_cache_dir() == tmp_path / "bimanual"
    built = PM.load_or_build_map(TINY, workers=1)
    path = PM.map_cache_path(TINY)
    assert path.parent == tmp_path / "bimanual" and path.is_file()
    assert built.equals(tiny)

    def no_build(*args, **kwargs):
        raise AssertionError("the cached map should have been loaded")

    monkeypatch.setattr(PM, "build_map", no_build)
    assert PM.load_or_build_map(TINY).equals(tiny)
    # Another cache folder, given explicitly.
    monkeypatch.undo()
    other = tmp_path / "other"
    PM.load_or_build_map(TINY, cache_dir=other, workers=1)
    assert PM.map_cache_path(TINY, other).is_file()


def _corrupt_truncated(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _corrupt_garbage(path):
    path.write_bytes(np.random.default_rng(0).bytes(5000))


def _corrupt_bytes_inside(path):
    data = bytearray(path.read_bytes())
    for i in range(200, len(data) - 200, 97):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _corrupt_model_hash(path):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["model_hash"] = np.str_("0" * 64)
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def _corrupt_shape(path):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["score"] = arrays["score"][:-1]
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def _corrupt_missing_array(path):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "eta"}
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


@pytest.mark.parametrize(
    "corrupt",
    [
        _corrupt_truncated,
        _corrupt_garbage,
        _corrupt_bytes_inside,
        _corrupt_model_hash,
        _corrupt_shape,
        _corrupt_missing_array,
    ],
)
def test_bad_cache_is_rebuilt_with_a_warning(corrupt, tiny, tmp_path):
    path = tiny.save(PM.map_cache_path(TINY, tmp_path))
    corrupt(path)
    with pytest.raises(PM.MapFileError):
        PM.PerformanceMap.load(path)
    with pytest.warns(PM.MapCacheWarning, match="rebuilding"):
        rebuilt = PM.load_or_build_map(TINY, cache_dir=tmp_path, workers=1)
    assert rebuilt.equals(tiny)
    assert PM.PerformanceMap.load(path).equals(tiny)  # rewritten whole


def test_map_of_other_parameters_is_rebuilt_with_a_warning(tiny, tmp_path):
    other = PM.MapParams(resolution=0.3, num_directions=6, num_rotations=4, num_q7=4)
    PM.build_map(other, workers=1).save(PM.map_cache_path(TINY, tmp_path))
    with pytest.raises(PM.MapMismatchError):
        PM.PerformanceMap.load(PM.map_cache_path(TINY, tmp_path), expect_params=TINY)
    with pytest.warns(PM.MapCacheWarning, match="stale"):
        assert PM.load_or_build_map(TINY, cache_dir=tmp_path, workers=1).equals(tiny)


def test_model_hash_covers_the_robot_constants(monkeypatch):
    h = PM.model_hash()
    assert len(h) == 64 and h == PM.model_hash()
    monkeypatch.setattr(PM.panda, "Q_MAX", PM.panda.Q_MAX + 1e-6)
    assert PM.model_hash() != h


# -- command line -------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_build_info_show(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert main(["map", "build", "--resolution", "0.3", "--workers", "2"]) == 0
    path = PM.map_cache_path(PM.MapParams(resolution=0.3))
    assert path.is_file() and str(tmp_path / "cache" / "bimanual") in str(path)
    assert "wrote" in capsys.readouterr().out

    assert main(["map", "info", "--resolution", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "voxels: 61152" in out  # 7 x 7 x 6 positions x 26 x 8 orientations
    assert "quantiles" in out and "histogram" in out and "#" in out

    html = tmp_path / "map.html"
    assert main(["map", "show", str(path), "--html", str(html)]) == 0
    paths = meshcat_paths(html)
    assert "/drake/performance_map" in paths
    assert any(p.startswith("/drake/visualizer/panda/panda_link7") for p in paths)

    out_file = tmp_path / "explicit.npz"
    assert main(["map", "build", "--resolution", "0.4", "-o", str(out_file)]) == 0
    assert PM.PerformanceMap.load(out_file).params.resolution == 0.4


def test_cli_bad_input_exits_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    out = tmp_path / "never.npz"
    assert main(["map", "build", "--resolution", "0", "-o", str(out)]) == 2
    assert "resolution" in capsys.readouterr().err
    assert not out.exists()
    # --workers 0 builds in this process, as on every command; a negative count is refused.
    with pytest.raises(SystemExit) as info:
        main(["map", "build", "--resolution", "0.3", "--workers", "-1", "-o", str(out)])
    assert info.value.code == 2
    assert "--workers: must be >= 0" in capsys.readouterr().err
    assert not out.exists()
    assert main(["map", "info", str(tmp_path / "missing.npz")]) == 2
    assert "no performance map" in capsys.readouterr().err
    assert main(["map", "info"]) == 2  # no cached map yet
    assert "map build" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a map" * 100)
    html = tmp_path / "bad.html"
    assert main(["map", "show", str(bad), "--html", str(html)]) == 2
    assert "not an .npz archive" in capsys.readouterr().err
    assert not html.exists()


def test_an_unwritable_cache_keeps_the_map_with_a_warning(tiny, unwritable, capsys):
    """Before: the map was built, then saving it into a read-only cache crashed."""
    with pytest.warns(PM.MapCacheWarning, match="performance map not cached"):
        built = PM.load_or_build_map(TINY, cache_dir=unwritable / "bimanual", workers=1)
    assert built.equals(tiny)
    out = unwritable / "map.npz"
    assert main(["map", "build", "--resolution", "0.3", "-o", str(out)]) == 2  # before the build
    err = capsys.readouterr().err
    assert "cannot write" in err and err.count("\n") == 1
