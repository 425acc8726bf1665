"""What a replay shows of the task: the cut lines, drill points and force arrows drawn on
the board, each arrow shown only during its operation (bimanual.replay)."""

import numpy as np
import pytest
from meshcat_html import meshcat_animation_tracks, meshcat_paths
from pydrake.geometry import StartMeshcat

from bimanual import replay
from bimanual.core.tasks import BoardSpec, Operation, Task
from bimanual.station import REPLAY_FPS

CUT_A = Operation("cut0-00", "cut", [0.05, -0.05, 0.01], [-40.0, -10.0, -15.0], [0, 0, 0], 1.5)
CUT_B = Operation("cut0-01", "cut", [0.02, -0.06, 0.01], [-36.0, -9.0, -13.0], [0, 0, 0], 1.5)
DRILL = Operation("drill0", "drill", [-0.01, 0.09, 0.01], [0.0, 0.0, -18.0], [0, 0, -1.0], 4.0)


def test_the_arrow_points_the_way_the_tool_pushes_and_ends_at_the_point():
    for force in ([0.0, 0.0, -18.0], [-40.0, -10.0, -15.0], [3.0, 0.0, 0.0]):
        X = replay.X_BArrow(np.array([0.1, 0.2, 0.01]), np.array(force))
        assert np.allclose(X.translation(), [0.1, 0.2, 0.01])
        z = X.rotation().matrix()[:, 2]
        assert np.allclose(z, -np.array(force) / np.linalg.norm(force))  # the tail is up +z
        assert np.allclose(X.rotation().matrix().T @ X.rotation().matrix(), np.eye(3))


def test_arrow_length_grows_with_the_force_within_its_bounds():
    assert replay.arrow_length(50.0) == pytest.approx(0.2)
    assert replay.arrow_length(20.0) < replay.arrow_length(30.0)
    assert replay.arrow_length(0.0) == replay.ARROW_MIN_M
    assert replay.arrow_length(1e4) == replay.ARROW_MAX_M


def test_cut_lines_join_a_cuts_points_in_order():
    lines = replay.cut_lines([CUT_A, DRILL, CUT_B])
    assert list(lines) == ["cut0"]
    assert np.allclose(lines["cut0"], np.c_[CUT_A.point_B, CUT_B.point_B])


def test_force_visibility_follows_the_windows_up_to_the_runs_end():
    windows = np.array([[1.0, 2.5], [3.0, 7.0], [8.0, 9.0]])
    rows = replay.force_visibility(windows, end_s=5.0)
    assert rows[0] == [(0.0, False), (1.0, True), (2.5, False)]
    assert rows[1] == [(0.0, False), (3.0, True), (5.0, False)]  # the run stopped at 5 s
    assert rows[2] == [(0.0, False)]  # never reached


def test_the_recording_shows_each_arrow_during_its_operation_only(tmp_path):
    task = Task(BoardSpec(), None, (CUT_A, CUT_B, DRILL))
    meshcat = StartMeshcat()
    arrows = replay.DrawTask(meshcat, task)
    assert set(arrows) == {"cut0-00", "cut0-01", "drill0"}
    meshcat.StartRecording(REPLAY_FPS, set_visualizations_while_recording=False)
    windows = np.array([[0.5, 2.0], [2.0, 3.5], [3.5, 7.5]])
    replay.RecordOperationForces(meshcat, arrows, ["cut0-00", "cut0-01", "drill0"], windows, 7.5)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    html = tmp_path / "replay.html"
    html.write_text(meshcat.StaticHtml())
    paths, tracks = meshcat_paths(html), meshcat_animation_tracks(html)
    board = replay.BOARD_PATH
    for name in ("task/cut/cut0", "task/drill/drill0", "task/force/drill0/head",
                 "task/force/cut0-00/shaft"):  # fmt: skip
        assert f"{board}/{name}" in paths, name
    fps = REPLAY_FPS
    for op_id, (start, end) in zip(arrows, windows, strict=True):
        keys = dict(tracks[arrows[op_id]][".visible"])
        shown = [frame for frame, visible in sorted(keys.items()) if visible]
        assert shown == [int(np.floor(start * fps))], (op_id, keys)
        assert keys[int(np.floor(end * fps))] is False
    # The cut arrows and the drill's differ in colour (by kind).
    assert replay.FORCE_RGBA["cut"].rgba.tolist() != replay.FORCE_RGBA["drill"].rgba.tolist()


def test_the_recording_shows_each_planned_tcp_path_during_its_segment(tmp_path):
    """Every carry and reach draws the TCP path of each arm it moves (world frame, the
    source's own path), shown from its segment's start to its end only."""
    from test_grasp_planner import regrasp_plan

    from bimanual.systems.promp_source import MakeProMPTrajectorySource

    plan = regrasp_plan()
    timeline, source = MakeProMPTrajectorySource(plan)
    meshcat = StartMeshcat()
    lines = replay.DrawTcpPaths(meshcat, timeline, source)
    moving = {(t.index, t.arm) for t in timeline.segments if t.kind == "reach"}
    assert moving and moving <= set(lines)
    carries = [t.index for t in timeline.segments if t.kind == "carry"]
    assert carries and all((k, a) in lines for k in carries for a in ("left", "right"))
    meshcat.StartRecording(REPLAY_FPS, set_visualizations_while_recording=False)
    replay.RecordTcpPaths(meshcat, lines, timeline, timeline.end_s)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    html = tmp_path / "replay.html"
    html.write_text(meshcat.StaticHtml())
    paths, tracks = meshcat_paths(html), meshcat_animation_tracks(html)
    for (k, arm), name in lines.items():
        assert name in paths
        keys = dict(tracks[name][".visible"])
        shown = [frame for frame, visible in sorted(keys.items()) if visible]
        assert shown == [int(np.floor(timeline.segments[k].start_s * REPLAY_FPS))], (k, arm)
        assert keys[int(np.floor(timeline.segments[k].end_s * REPLAY_FPS))] is False
