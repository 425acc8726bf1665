"""``bimanual diagram``: draw the simulation Diagram of a plan.

    bimanual diagram --svg PATH [--plan plan.json | TASK.yaml] [--depth N]

The Diagram is :func:`bimanual.simulate.MakeSimulationDiagram`'s for the plan (``--plan``),
for a task planned now (``TASK.yaml``, ``--planner``, ``--seed``), or, with neither, for
the hand-built two-arm hold with one drilling (:func:`bimanual.simulate.hold_plan`). Its
Graphviz text (``Diagram.GetGraphvizString``, nested diagrams to ``--depth``, default 1:
the station as one block) is rendered to SVG with Graphviz's ``dot`` when it is
installed; otherwise the ``.dot`` file is written beside PATH and the command says so
(render it with ``dot -Tsvg FILE.dot -o PATH``).
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from . import add_planner_args, add_progress_arg, add_scenario_args, load_scenario_from_args


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "diagram",
        help="draw the simulation Diagram (Graphviz SVG)",
        description="Writes the simulation Diagram of a plan as an SVG (Graphviz dot), or "
        "its .dot text when dot is not installed.",
    )
    p.add_argument("task", nargs="?", type=Path, default=None, help="task YAML to plan")
    p.add_argument("--plan", type=Path, default=None, help="plan JSON")
    add_planner_args(p, " for TASK.yaml")
    p.add_argument("--svg", type=Path, required=True, help="SVG file to write")
    p.add_argument(
        "--depth", type=int, default=1, help="levels of nested diagrams to draw (default 1)"
    )
    add_progress_arg(p)
    add_scenario_args(p)
    p.set_defaults(func=run, stages=True)


def default_plan(scenario):
    """The two-arm hold at the scenario's board pose with one 4 s drilling."""
    from ..core.tasks import BoardSpec, Operation, Task
    from ..simulate import hold_plan

    board = BoardSpec(scenario.board.size_m, scenario.board.mass_kg)
    top = 0.5 * float(board.size_m[2])
    drill = Operation("drill0", "drill", [0.1, 0.05, top], [0, 0, -18.0], [0, 0, -1.0], 4.0)
    return hold_plan(scenario, Task(board, None, (drill,)))


def render_svg(dot_text: str, svg: Path) -> Path:
    """Renders Graphviz text to ``svg`` with ``dot`` (atomically); without ``dot``, writes
    ``svg`` with the suffix ``.dot`` instead. Returns the file written."""
    from ..errors import OutputError
    from ..io import atomic_write, atomic_write_text

    dot = shutil.which("dot")
    if dot is None:
        return atomic_write_text(svg.with_suffix(".dot"), dot_text)
    done = subprocess.run([dot, "-Tsvg"], input=dot_text.encode(), capture_output=True, check=False)
    if done.returncode != 0:
        raise OutputError(f"dot failed: {done.stderr.decode(errors='replace').strip()}")
    return atomic_write(svg, lambda tmp: tmp.write_bytes(done.stdout))


def run(args) -> int:
    from ..errors import BimanualError
    from ..simulate import MakeSimulationDiagram

    if args.plan is not None and args.task is not None:
        raise BimanualError("diagram: give --plan or TASK.yaml, not both")
    if args.depth < 0:
        raise BimanualError(f"diagram: --depth must be >= 0, got {args.depth}")
    from ..io import check_outputs

    svg = args.svg if shutil.which("dot") is not None else args.svg.with_suffix(".dot")
    check_outputs({"--svg": svg}, inputs=[args.task, args.plan, args.scenario_file])
    scenario = load_scenario_from_args(args)
    if args.plan is not None or args.task is not None:
        from .simulate import load_or_plan

        task = None
        if args.task is not None:
            from ..core.tasks import load_task

            task = load_task(args.task)
        if args.plan is not None:
            from ..core.plan import Plan

            plan = Plan.load(args.plan)
        else:
            plan = load_or_plan(args, task, scenario)
    else:
        plan = default_plan(scenario)
    sim = MakeSimulationDiagram(plan, scenario)
    text = sim.diagram.GetGraphvizString(max_depth=args.depth)
    written = render_svg(text, args.svg)
    if written != args.svg:
        print(f"Graphviz's dot is not installed: wrote {written}; render it with")
        print(f"  dot -Tsvg {written} -o {args.svg}")
    else:
        print(f"wrote {written}")
    return 0
