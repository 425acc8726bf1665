"""``bimanual map``: build, summarise and show the motion performance map.

    bimanual map build [--resolution R] [--workers W] [--no-progress] [-o PATH]
    bimanual map info [PATH] [--resolution R]
    bimanual map show [PATH] [--resolution R] [--html PATH]

``--workers`` 0 and 1 both build in this process. Without PATH, ``info`` and ``show``
read the cached map of the given resolution (and the default orientation and q7 sets),
the file that ``build`` writes by default and that
:func:`bimanual.core.performance_map.load_or_build_map` uses.

:func:`DrawPerformanceMap` and :func:`AddPandaToMeshcat` draw a map and the arm into any
Meshcat (the notebooks use them too).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from . import add_progress_arg, add_workers_arg, publish_or_serve

HISTOGRAM_WIDTH = 40  # characters of the longest histogram bar


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "map",
        help="the motion performance map: build, info, show",
        description="The motion performance map (a voxel grid of reachable TCP poses "
        "scored by manipulability and joint-limit distance, which ranks the planner's "
        "grasps): build it into the cache or a file, print its counts, or show it.",
    )
    sub = p.add_subparsers(dest="map_command", required=True, metavar="{build,info,show}")

    b = sub.add_parser(
        "build",
        help="build the map and write it (default: the cache)",
        description="Builds the map of the given resolution (inverse kinematics over a grid "
        "of TCP positions and orientations, in parallel) and writes it as .npz: by default "
        "into the cache that the planner reads (bimanual.core.performance_map."
        "load_or_build_map), so that planning does not build it first.",
    )
    _add_resolution(b)
    add_workers_arg(b, "building the map", None)
    b.add_argument("-o", "--output", type=Path, default=None, help="output .npz file")
    add_progress_arg(b)
    b.set_defaults(func=run_build, stages=True)

    i = sub.add_parser(
        "info",
        help="voxel counts and the score distribution of a map",
        description="Prints a map's parameters, voxel counts, reachable fraction, score "
        "quantiles and a histogram of the scores (the cached map by default).",
    )
    _add_map_args(i)
    i.set_defaults(func=run_info)

    s = sub.add_parser(
        "show",
        help="show a map and the arm in Meshcat",
        description="Draws the best score of each grid position as coloured points (viridis, "
        "scaled to the map's best score) beside one Panda at its ready pose, in Meshcat or "
        "as a static HTML page with --html.",
    )
    _add_map_args(s)
    s.add_argument("--html", type=Path, default=None, help="write a static HTML page and exit")
    s.set_defaults(func=run_show)


def _add_resolution(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--resolution", type=float, default=0.1, help="grid spacing of the positions [m]"
    )


def _add_map_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "path", nargs="?", type=Path, default=None, help="map file (default: the cached map)"
    )
    _add_resolution(p)


def _params(args):
    from ..core.performance_map import MapParams

    return MapParams(resolution=args.resolution)


def _map_path(args) -> Path:
    from ..core.performance_map import map_cache_path

    return args.path if args.path is not None else map_cache_path(_params(args))


def _load(args):
    """The map named by the arguments; a stale map is read anyway, with a note."""
    from ..core.performance_map import PerformanceMap, model_hash

    path = _map_path(args)
    if args.path is None and not path.exists():
        from ..errors import BimanualError

        raise BimanualError(
            f"{path}: no cached map at resolution {args.resolution} m; "
            "run `bimanual map build` first"
        )
    pmap = PerformanceMap.load(path, check_model=False)
    if pmap.model_hash != model_hash():
        print(f"note: {path} was built for another robot model; rebuild it")
    return path, pmap


# ---------------------------------------------------------------------------------------
# build
# ---------------------------------------------------------------------------------------


def run_build(args) -> int:
    from tqdm import tqdm

    from ..core.performance_map import build_map, map_cache_path
    from ..io import check_output

    params = _params(args)
    path = args.output if args.output is not None else map_cache_path(params)
    check_output(path, what="map file")
    t0 = time.perf_counter()
    total = int(np.prod(params.grid_shape))
    with tqdm(total=total, unit="pos", desc="map", disable=args.no_progress) as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        workers = None if args.workers is None else max(args.workers, 1)
        pmap = build_map(params, workers=workers, progress=progress)
    elapsed = time.perf_counter() - t0
    pmap.save(path)
    s = pmap.summary()
    print(
        f"built {s['voxels']} voxels ({s['reachable_fraction']:.1%} reachable) "
        f"in {elapsed:.1f} s; wrote {path}"
    )
    return 0


# ---------------------------------------------------------------------------------------
# info
# ---------------------------------------------------------------------------------------


def format_summary(pmap, path: Path | None = None) -> str:
    """A text report of a map: parameters, voxel counts, quantiles, histogram."""
    p = pmap.params
    s = pmap.summary()
    nx, ny, nz = s["grid_shape"]
    norms = s["normalizers"]
    lines = []
    if path is not None:
        lines.append(f"map: {path}")
    lines += [
        f"grid: {nx} x {ny} x {nz} positions at {p.resolution:g} m in the box "
        f"{list(p.lower)} .. {list(p.upper)} m (arm base frame)",
        f"orientations: {s['directions']} directions ({p.direction_set}) x "
        f"{s['rotations']} rotations; {p.num_q7} q7 samples; {p.swivel_bins} swivel bins; "
        f"k = {p.joint_limit_k:g}",
        f"voxels: {s['voxels']}, reachable {s['reachable_voxels']} "
        f"({s['reachable_fraction']:.1%}); positions with a reachable orientation: "
        f"{s['reachable_positions']} of {s['positions']}",
        f"normalisers: max m {norms['m']:.4f} m^3, max eta {norms['eta']:g} bins, "
        f"max l {norms['l']:.3f}",
        "score of reachable voxels, quantiles:",
        "  " + "  ".join(f"{q:.0%}: {v:.4f}" for q, v in s["quantiles"].items()),
        "histogram:",
    ]
    counts, edges = s["histogram"], s["histogram_edges"]
    top = max(int(counts.max()), 1)
    for c, lo, hi in zip(counts, edges[:-1], edges[1:], strict=True):
        bar = "#" * (int(np.ceil(HISTOGRAM_WIDTH * c / top)) if c else 0)
        lines.append(f"  [{lo:.3f}, {hi:.3f}) {c:>9d} {bar}")
    return "\n".join(lines)


def run_info(args) -> int:
    path, pmap = _load(args)
    print(format_summary(pmap, path))
    return 0


# ---------------------------------------------------------------------------------------
# show
# ---------------------------------------------------------------------------------------


def DrawPerformanceMap(
    meshcat,
    pmap,
    *,
    path: str = "performance_map",
    X_WBase=None,
    point_size: float = 0.025,
    min_score: float = 0.0,
) -> int:
    """Draws the best score per grid position as coloured points (viridis, scaled to the
    map's best score; positions with no reachable orientation, or scoring at most
    ``min_score``, are left out).

    Args:
        meshcat: a pydrake Meshcat.
        pmap: a :class:`~bimanual.core.performance_map.PerformanceMap`.
        path: Meshcat path of the point cloud.
        X_WBase: pose of the arm's base in the world (RigidTransform or (4, 4)); default
            identity.
        point_size: point size [m].
        min_score: positions at or below this score are not drawn.

    Returns:
        the number of points drawn.
    """
    from matplotlib import colormaps
    from pydrake.perception import BaseField, Fields, PointCloud

    best = pmap.best_orientation_per_position()
    keep = best.score > min_score
    p = best.position[keep]
    if X_WBase is not None:
        X = X_WBase.GetAsMatrix4() if hasattr(X_WBase, "GetAsMatrix4") else np.asarray(X_WBase)
        p = p @ X[:3, :3].T + X[:3, 3]
    s = best.score[keep]
    colours = colormaps["viridis"](s / s.max() if s.size else s)[:, :3]
    cloud = PointCloud(len(p), Fields(BaseField.kXYZs | BaseField.kRGBs))
    cloud.mutable_xyzs()[:] = p.T
    cloud.mutable_rgbs()[:] = np.round(255 * colours.T).astype(np.uint8)
    meshcat.SetObject(path, cloud, point_size=point_size)
    return len(p)


def AddPandaToMeshcat(meshcat, q=None):
    """Publishes one Panda (``PANDA_URDF_URL``, base at the world origin) at joint
    positions q (7,) [rad] (default ``Q_READY``) to Meshcat, through a MultibodyPlant,
    SceneGraph and MeshcatVisualizer. Returns the diagram and its context."""
    from pydrake.geometry import MeshcatVisualizer
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from ..core.panda import JOINT_NAMES, Q_READY
    from ..models import PANDA_URDF_URL, ConfigureParser

    q = Q_READY if q is None else np.asarray(q, dtype=float)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    ConfigureParser(Parser(plant)).AddModelsFromUrl(PANDA_URDF_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0"))
    plant.Finalize()
    MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    for name, value in zip(JOINT_NAMES, q, strict=True):
        plant.GetJointByName(name).set_angle(plant_context, float(value))
    diagram.ForcedPublish(context)
    return diagram, context


def run_show(args) -> int:
    from pydrake.geometry import StartMeshcat

    from ..io import check_outputs

    check_outputs({"--html": args.html}, inputs=[_map_path(args)])
    path, pmap = _load(args)
    meshcat = StartMeshcat()
    AddPandaToMeshcat(meshcat)
    n = DrawPerformanceMap(meshcat, pmap)
    print(f"{path}: {n} positions drawn, coloured by their best score")
    return publish_or_serve(meshcat, args.html)
