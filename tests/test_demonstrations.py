"""Synthetic demonstrations (seeded reaching model) and the CSV/NPZ demonstration loader."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bimanual.core.demonstrations import (
    CSV_COLUMNS,
    DEFAULT_DEMO_SEED,
    NUM_DEMOS,
    QUAT_NORM_TOL,
    Demonstration,
    DemonstrationError,
    HumanReachingModel,
    bell,
    load_demonstration,
    load_demonstrations,
    minimum_jerk,
    reaching_motion,
    save_demonstration,
    synthetic_demonstrations,
)
from bimanual.errors import BimanualError


def _pose(p, rpy):
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    X[:3, 3] = p
    return X


def _write_csv(path, rows, header=None):
    lines = [header if header is not None else ",".join(CSV_COLUMNS)] + [
        ",".join(str(v) for v in row) for row in rows
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _good_rows(n=5):
    return [[0.1 * i, 0.1 * i, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0] for i in range(n)]


# --- the reaching model ------------------------------------------------------------------


def test_minimum_jerk_and_bell_profiles():
    tau = np.linspace(0.0, 1.0, 2001)
    s = minimum_jerk(tau)
    assert s[0] == 0.0 and s[-1] == 1.0
    assert np.all(np.diff(s) >= 0.0)
    ds = np.gradient(s, tau)
    assert abs(ds[0]) < 1e-5 and abs(ds[-1]) < 1e-5
    assert ds.max() == pytest.approx(1.875, abs=1e-5)  # peak speed of minimum jerk
    for peak in (0.35, 0.5, 0.65):
        b = bell(tau, peak)
        assert b[0] == 0.0 and b[-1] == 0.0
        assert tau[np.argmax(b)] == pytest.approx(peak, abs=1e-3)
        assert b.max() == pytest.approx(1.0, abs=1e-6)
        # Flat at both ends: the difference quotient over 1e-6 vanishes.
        h = 1e-6
        assert bell(h, peak) / h < 1e-4 and bell(1.0 - h, peak) / h < 1e-4
    assert np.allclose(bell(tau), 64 * tau**3 * (1 - tau) ** 3)


def test_reaching_motion_known_midpoint_and_ends():
    X0 = _pose([0.4, -0.2, 0.3], [np.pi, 0.0, 0.0])
    X1 = _pose([0.6, 0.2, 0.2], [np.pi, 0.0, np.pi / 2])
    demo = reaching_motion(X0, X1, duration_s=2.0, rate_hz=100.0, lift_m=0.1)
    assert demo.num_samples == 201
    assert demo.duration_s == pytest.approx(2.0)
    X = demo.X_WG()
    assert np.allclose(X[0], X0, atol=1e-12) and np.allclose(X[-1], X1, atol=1e-12)
    mid = X[100]
    # Minimum jerk is at half way at tau = 0.5; the bell lift peaks there.
    assert np.allclose(mid[:3, 3], 0.5 * (X0[:3, 3] + X1[:3, 3]) + [0.0, 0.0, 0.1], atol=1e-12)
    # Slerp at s = 0.5 is half the relative rotation (45 deg about world z).
    R_rel = X0[:3, :3].T @ mid[:3, :3]
    assert np.linalg.norm(Rotation.from_matrix(R_rel).as_rotvec()) == pytest.approx(np.pi / 4)
    # Starts and ends at rest.
    v = np.gradient(demo.p_WG, demo.t, axis=0)
    assert np.abs(v[0]).max() < 1e-3 and np.abs(v[-1]).max() < 1e-3


def test_synthetic_demonstrations_are_deterministic():
    a = synthetic_demonstrations()
    b = synthetic_demonstrations(seed=DEFAULT_DEMO_SEED)
    c = synthetic_demonstrations(seed=DEFAULT_DEMO_SEED + 1)
    assert len(a) == NUM_DEMOS
    for da, db in zip(a, b, strict=True):
        assert np.array_equal(da.t, db.t)
        assert np.array_equal(da.p_WG, db.p_WG)
        assert np.array_equal(da.quat_WG, db.quat_WG)
    assert not np.array_equal(a[0].p_WG[-1], c[0].p_WG[-1])
    assert [d.name for d in a] == [f"synthetic-{i}" for i in range(NUM_DEMOS)]


def test_synthetic_demonstrations_follow_the_model():
    model = HumanReachingModel()
    demos = synthetic_demonstrations(model=model)
    durations = [d.duration_s for d in demos]
    assert min(durations) >= model.duration_s[0] - 0.01
    assert max(durations) <= model.duration_s[1] + 0.01
    assert len(set(durations)) > 1  # timing varies
    for d in demos:
        assert np.allclose(np.diff(d.t), 1.0 / model.rate_hz)
        assert np.allclose(np.linalg.norm(d.quat_WG, axis=1), 1.0)
        # Close to the nominal end points (jitter 2 cm per axis).
        assert np.linalg.norm(d.p_WG[0] - model.p_W_start) < 0.1
        assert np.linalg.norm(d.p_WG[-1] - model.p_W_goal) < 0.1
        # Lifted mid-motion above the straight line, within the lift range and noise.
        i = d.num_samples // 2
        straight = 0.5 * (d.p_WG[0, 2] + d.p_WG[-1, 2])
        assert 0.02 < d.p_WG[i, 2] - straight < model.lift_height_m[1] + 0.05
        # At rest at both ends.
        v = np.gradient(d.p_WG, d.t, axis=0)
        assert np.abs(v[[0, -1]]).max() < 5e-3 < 0.1 < np.abs(v).max()


def test_model_rejects_bad_parameters():
    with pytest.raises(DemonstrationError, match="duration_s"):
        HumanReachingModel(duration_s=(2.0, 1.0))
    with pytest.raises(DemonstrationError, match="via_time"):
        HumanReachingModel(via_time=(0.0, 0.5))
    with pytest.raises(DemonstrationError, match="via_offset_m"):
        HumanReachingModel(via_offset_m=-1.0)
    with pytest.raises(DemonstrationError, match="n must be"):
        synthetic_demonstrations(n=0)
    assert issubclass(DemonstrationError, BimanualError)


# --- files -------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip(tmp_path, suffix):
    demo = synthetic_demonstrations(n=1)[0]
    path = save_demonstration(demo, tmp_path / f"demo{suffix}")
    back = load_demonstration(path)
    assert back.name == f"demo{suffix}"
    assert np.array_equal(back.t, demo.t)
    assert np.array_equal(back.p_WG, demo.p_WG)
    assert np.allclose(back.quat_WG, demo.quat_WG, atol=1e-15)


def test_load_folder(tmp_path):
    demos = synthetic_demonstrations(n=3)
    save_demonstration(demos[0], tmp_path / "a.csv")
    save_demonstration(demos[1], tmp_path / "b.npz")
    save_demonstration(demos[2], tmp_path / "c.csv")
    (tmp_path / "notes.txt").write_text("ignored")
    loaded = load_demonstrations(tmp_path)
    assert [d.name for d in loaded] == ["a.csv", "b.npz", "c.csv"]
    assert np.array_equal(loaded[1].p_WG, demos[1].p_WG)
    assert [d.name for d in load_demonstrations(tmp_path / "b.npz")] == ["b.npz"]
    assert len(load_demonstrations([tmp_path / "a.csv", tmp_path / "c.csv"])) == 2
    (tmp_path / "empty").mkdir()
    with pytest.raises(DemonstrationError, match="empty: holds no"):
        load_demonstrations(tmp_path / "empty")
    with pytest.raises(DemonstrationError, match="missing: not a folder"):
        load_demonstrations(tmp_path / "missing")


def test_csv_columns_in_any_order_and_extra_columns(tmp_path):
    rows = _good_rows()
    order = ["qz", "t", "note", "x", "qw", "y", "qx", "z", "qy"]
    by_name = dict(zip(CSV_COLUMNS, np.array(rows).T, strict=True))
    table = [[by_name[c][i] if c in by_name else 7 for c in order] for i in range(len(rows))]
    path = _write_csv(tmp_path / "shuffled.csv", table, header=",".join(order))
    demo = load_demonstration(path)
    assert np.allclose(demo.p_WG[:, 0], [0.0, 0.1, 0.2, 0.3, 0.4])
    assert np.allclose(demo.quat_WG, [1.0, 0.0, 0.0, 0.0])


def test_near_unit_quaternion_is_normalised(tmp_path):
    rows = _good_rows()
    rows[2][4] = 1.0 + 0.5 * QUAT_NORM_TOL
    demo = load_demonstration(_write_csv(tmp_path / "near.csv", rows))
    assert np.allclose(np.linalg.norm(demo.quat_WG, axis=1), 1.0, atol=1e-15)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda r: r[3].__setitem__(0, 0.1), "line 5: time 0.1 s does not increase"),
        (lambda r: r[1].__setitem__(2, float("nan")), "line 3: position is not finite"),
        (lambda r: r[0].__setitem__(4, 2.0), "line 2: quaternion norm 2 is not 1"),
        (lambda r: r[2].__setitem__(7, "inf"), "line 4: quaternion is not finite"),
        (lambda r: r[4].__setitem__(1, "abc"), "line 6: column x: not a number"),
    ],
)
def test_bad_csv_names_file_and_line(tmp_path, edit, message):
    rows = _good_rows()
    edit(rows)
    path = _write_csv(tmp_path / "bad.csv", rows)
    with pytest.raises(DemonstrationError) as e:
        load_demonstration(path)
    assert str(path) in str(e.value)
    assert message in str(e.value)


def test_csv_missing_column_or_header(tmp_path):
    header = ",".join(c for c in CSV_COLUMNS if c != "qy")
    rows = [r[:7] for r in _good_rows()]
    path = _write_csv(tmp_path / "noqy.csv", rows, header=header)
    with pytest.raises(DemonstrationError, match=r"noqy\.csv: header row lacks column\(s\) qy"):
        load_demonstration(path)
    # A file without a header: its first data row is read as the header.
    path = tmp_path / "noheader.csv"
    path.write_text("0,0,0,0,1,0,0,0\n0.1,0,0,0,1,0,0,0\n")
    with pytest.raises(DemonstrationError, match="noheader.csv: header row lacks"):
        load_demonstration(path)
    path = tmp_path / "empty.csv"
    path.write_text("")
    with pytest.raises(DemonstrationError, match="empty.csv: empty file"):
        load_demonstration(path)
    path = _write_csv(tmp_path / "onlyheader.csv", [])
    with pytest.raises(DemonstrationError, match="onlyheader.csv: no data rows"):
        load_demonstration(path)


def test_bad_npz_names_file_and_sample(tmp_path):
    t = np.linspace(0.0, 1.0, 5)
    p = np.zeros((5, 3))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (5, 1))
    path = tmp_path / "missing.npz"
    np.savez(path, t=t, p=p)
    with pytest.raises(DemonstrationError, match=r"missing\.npz: lacks array\(s\) quat_wxyz"):
        load_demonstration(path)
    t_bad = t.copy()
    t_bad[3] = t_bad[2]
    path = tmp_path / "time.npz"
    np.savez(path, t=t_bad, p=p, quat_wxyz=q)
    with pytest.raises(DemonstrationError, match=r"time\.npz: sample 3: time .* does not increase"):
        load_demonstration(path)
    q_bad = q.copy()
    q_bad[4] = [0.5, 0.0, 0.0, 0.0]
    path = tmp_path / "quat.npz"
    np.savez(path, t=t, p=p, quat_wxyz=q_bad)
    with pytest.raises(DemonstrationError, match=r"quat\.npz: sample 4: quaternion norm 0\.5"):
        load_demonstration(path)
    path = tmp_path / "shape.npz"
    np.savez(path, t=t, p=np.zeros((5, 2)), quat_wxyz=q)
    with pytest.raises(DemonstrationError, match=r"shape\.npz: positions must have shape \(5, 3\)"):
        load_demonstration(path)
    path = tmp_path / "garbage.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(DemonstrationError, match="garbage.npz: cannot read"):
        load_demonstration(path)


def test_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(DemonstrationError, match="nothere.csv: no such"):
        load_demonstration(tmp_path / "nothere.csv")
    path = tmp_path / "demo.json"
    path.write_text("{}")
    with pytest.raises(DemonstrationError, match="demo.json: unknown demonstration format"):
        load_demonstration(path)
    demo = synthetic_demonstrations(n=1)[0]
    with pytest.raises(DemonstrationError, match="unknown demonstration format"):
        save_demonstration(demo, tmp_path / "demo.txt")


def test_demonstration_validates_arrays():
    t = np.array([0.0, 1.0])
    with pytest.raises(DemonstrationError, match="arr: quaternions must have shape"):
        Demonstration(t=t, p_WG=np.zeros((2, 3)), quat_WG=np.zeros((2, 3)), name="arr")
    with pytest.raises(DemonstrationError, match="t must be 1-D with >= 2 samples"):
        Demonstration(t=t[:1], p_WG=np.zeros((1, 3)), quat_WG=np.array([[1.0, 0, 0, 0]]))
