"""What a replay shows of the task, beside Drake's geometry (README "Replays").

:func:`DrawTask` draws a task's operations on the board, under the board body's Meshcat
path (:data:`BOARD_PATH`), so that they move with it: each drill point as a small disc,
each cut as a line through its points, and each operation's force as an arrow at its
point, its length proportional to the force (:data:`ARROW_M_PER_N`, clamped), coloured by
kind (:data:`FORCE_RGBA`), pointing the way the tool pushes. The arrows are hidden;
:func:`RecordOperationForces` writes into the Meshcat recording when each one shows: from
the start to the end of its operation's window (:func:`force_visibility`), so that the
HTML replay shows the active operation's force and nothing else.

:func:`DrawTcpPaths` draws, in the world frame, each arm's planned TCP path of every carry
and reach (the trajectory source's own path, what the QP tracks) as a line coloured by
arm (:data:`TCP_PATH_RGBA`), hidden; :func:`RecordTcpPaths` shows each during its
segment, so that the replay shows where the hands are meant to go in the current motion.

The drawings are scene-tree objects, not animated geometry: a recording animates only
their visibility (``SetProperty(frame, path, "visible", ...)``), which costs a few bytes
per operation, not per frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, MeshcatCone, Rgba
from pydrake.math import RigidTransform, RotationMatrix

from .core.tasks import Operation, Task
from .station import BOARD_BODY, BOARD_MODEL

BOARD_PATH = f"/drake/visual/{BOARD_MODEL}/{BOARD_BODY}"
"""The board body's frame in Meshcat (the station's illustration layer, prefix
``visual``): what is drawn under it moves with the board."""

TASK_PATH = f"{BOARD_PATH}/task"
"""Where :func:`DrawTask` draws: ``force/<operation id>`` (the arrows), ``drill/<id>``,
``cut/<name>``."""

FORCE_RGBA = {"cut": Rgba(0.95, 0.4, 0.05, 1.0), "drill": Rgba(0.1, 0.45, 0.95, 1.0)}
"""The arrow's colour by operation kind: orange for a cut, blue for a drilling."""

MARK_RGBA = {"cut": Rgba(0.8, 0.2, 0.0, 1.0), "drill": Rgba(0.0, 0.2, 0.7, 1.0)}
"""The colour of the cut lines and drill points on the board."""

ARROW_M_PER_N = 0.004
"""Arrow length per newton of force [m/N] (50 N: 0.2 m)."""

ARROW_MIN_M = 0.05
ARROW_MAX_M = 0.3
"""The arrow's length is clamped to [ARROW_MIN_M, ARROW_MAX_M] [m]."""

TCP_PATHS_PATH = "/drake/tcp_paths"
"""Where :func:`DrawTcpPaths` draws: ``seg<k>/<arm>`` (world frame)."""

TCP_PATH_RGBA = {"left": Rgba(0.15, 0.65, 0.2, 1.0), "right": Rgba(0.65, 0.15, 0.65, 1.0)}
"""The planned TCP path's colour by arm: green for the left, purple for the right."""

TCP_PATH_POINTS = 200
"""Most points of one drawn TCP path (the source's samples, thinned evenly)."""

ARROW_RADIUS_M = 0.006
"""The shaft's radius [m]; the head is 3 times as wide and 25 % of the length."""


def arrow_length(force_N: float) -> float:
    """The arrow's length for a force of ``force_N`` [N] -> [m]."""
    return float(np.clip(ARROW_M_PER_N * force_N, ARROW_MIN_M, ARROW_MAX_M))


def X_BArrow(point_B: np.ndarray, force_B: np.ndarray) -> RigidTransform:
    """The arrow's frame A in the board frame B: its origin at the point of application
    ``point_B`` [m], its +z axis against ``force_B`` (the arrow's tip at the origin, its
    tail up +z: it points the way the tool pushes)."""
    f = np.asarray(force_B, dtype=float)
    norm = float(np.linalg.norm(f))
    z = -f / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
    return RigidTransform(RotationMatrix.MakeFromOneVector(z, 2), np.asarray(point_B, float))


def _draw_arrow(meshcat: Meshcat, path: str, length: float, rgba: Rgba) -> None:
    """An arrow of ``length`` [m] along +z of ``path``'s frame, its tip at the origin."""
    head = 0.25 * length
    meshcat.SetObject(f"{path}/head", MeshcatCone(head, 3 * ARROW_RADIUS_M, 3 * ARROW_RADIUS_M),
                      rgba)  # fmt: skip
    meshcat.SetObject(f"{path}/shaft", Cylinder(ARROW_RADIUS_M, length - head), rgba)
    meshcat.SetTransform(f"{path}/shaft", RigidTransform([0.0, 0.0, head + 0.5 * (length - head)]))


def cut_lines(operations: Sequence[Operation]) -> dict[str, np.ndarray]:
    """The task's cuts as polylines: operations ``cut<i>-<k>`` (the generators' names)
    grouped by ``cut<i>``, their points in order -> {name: (3, n) points in B [m]}. A cut
    operation without a ``-`` in its id is a line of its own (one point)."""
    lines: dict[str, list[np.ndarray]] = {}
    for op in operations:
        if op.kind == "cut":
            lines.setdefault(op.id.rsplit("-", 1)[0], []).append(op.point_B)
    return {name: np.array(points, dtype=float).T for name, points in lines.items()}


def DrawTask(meshcat: Meshcat, task: Task, path: str = TASK_PATH) -> dict[str, str]:
    """Draws ``task``'s operations on the board (module docstring) and returns the Meshcat
    path of each operation's force arrow, by operation id (hidden until
    :func:`RecordOperationForces` shows them). Call it after the visualiser has
    initialised (it deletes its prefix then)."""
    lift = np.array([0.0, 0.0, 0.001])  # just above the surface, so it is not z-fought
    for op in task.operations:
        if op.kind == "drill":
            mark = f"{path}/drill/{op.id}"
            meshcat.SetObject(mark, Cylinder(0.008, 0.002), MARK_RGBA["drill"])
            meshcat.SetTransform(mark, RigidTransform(op.point_B + lift))
    for name, points in cut_lines(task.operations).items():
        line = points + lift[:, None]
        if line.shape[1] == 1:  # one point: a short dash along x
            line = np.c_[line - [[0.005], [0], [0]], line + [[0.005], [0], [0]]]
        meshcat.SetLine(f"{path}/cut/{name}", line, line_width=4.0, rgba=MARK_RGBA["cut"])
    arrows = {}
    for op in task.operations:
        arrow = f"{path}/force/{op.id}"
        _draw_arrow(meshcat, arrow, arrow_length(op.force_N), FORCE_RGBA[op.kind])
        meshcat.SetTransform(arrow, X_BArrow(op.point_B, op.force_B))
        meshcat.SetProperty(arrow, "visible", False)
        arrows[op.id] = arrow
    return arrows


def force_visibility(windows: np.ndarray, end_s: float) -> list[list[tuple[float, bool]]]:
    """When each operation's arrow shows: for each window ``(start, end)`` [s] of
    ``windows`` (n, 2), the changes ``(t, visible)``: hidden at 0, shown at its start and
    hidden at its end, the times clipped to ``end_s`` (a run that stopped early); a
    window that starts at or after ``end_s`` stays hidden."""
    changes = []
    for start, end in np.asarray(windows, dtype=float).reshape(-1, 2):
        row = [(0.0, False)]
        if start < end_s:
            row += [(float(start), True), (float(min(end, end_s)), False)]
        changes.append(row)
    return changes


def RecordOperationForces(
    meshcat: Meshcat,
    arrows: dict[str, str],
    operation_ids: Sequence[str],
    windows: np.ndarray,
    end_s: float,
) -> None:
    """Writes into ``meshcat``'s recording when each arrow of :func:`DrawTask` shows: the
    operation ``operation_ids[i]`` during ``windows[i]`` [s] (the plan's timeline), up to
    ``end_s`` [s] (:func:`force_visibility`). Call it before ``PublishRecording``."""
    animation = meshcat.get_mutable_recording()
    for op_id, row in zip(operation_ids, force_visibility(windows, end_s), strict=True):
        for t, visible in row:
            animation.SetProperty(animation.frame(t), arrows[op_id], "visible", visible)


def DrawTcpPaths(meshcat: Meshcat, timeline, source, path: str = TCP_PATHS_PATH) -> dict:
    """Draws each arm's TCP path of every carry and reach that moves it (the trajectory
    source's stored path, world frame; :meth:`~bimanual.systems.promp_source.
    ProMPTrajectorySource.path`) as a hidden line under ``path``; returns
    ``{(segment, arm): meshcat path}``. An arm whose path stands still (a reach's holder)
    gets none."""
    lines = {}
    for timing in timeline.segments:
        if timing.kind not in ("carry", "reach"):
            continue
        for arm in ("left", "right"):
            X = np.asarray(source.path(timing.index, arm).X, dtype=float)
            p = X[:, :3, 3]
            if len(p) < 2 or np.ptp(p, axis=0).max() < 1e-4:
                continue
            idx = np.unique(np.linspace(0, len(p) - 1, min(len(p), TCP_PATH_POINTS)).astype(int))
            name = f"{path}/seg{timing.index}/{arm}"
            meshcat.SetLine(name, np.asfortranarray(p[idx].T), line_width=3.0,
                            rgba=TCP_PATH_RGBA[arm])  # fmt: skip
            meshcat.SetProperty(name, "visible", False)
            lines[(timing.index, arm)] = name
    return lines


def RecordTcpPaths(meshcat: Meshcat, lines: dict, timeline, end_s: float) -> None:
    """Writes into ``meshcat``'s recording when each line of :func:`DrawTcpPaths` shows:
    from the start to the end of its segment (the timeline), up to ``end_s`` [s] (the run's
    end: :func:`force_visibility`). Call it before ``PublishRecording``."""
    animation = meshcat.get_mutable_recording()
    keys = list(lines)
    windows = np.array([[timeline.segments[k].start_s, timeline.segments[k].end_s]
                        for k, _ in keys]).reshape(-1, 2)  # fmt: skip
    for key, row in zip(keys, force_visibility(windows, end_s), strict=True):
        for t, visible in row:
            animation.SetProperty(animation.frame(t), lines[key], "visible", visible)
