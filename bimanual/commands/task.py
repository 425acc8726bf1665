"""``bimanual task``: generate force-operation task files (paper Sec. IV) and show them.

bimanual task generate --kind cutting|drilling|combined --seed N -o FILE
bimanual task show FILE
"""

from pathlib import Path

from ..core.tasks import TASK_KINDS, generate_task, load_task, save_task, task_table


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "task",
        help="generate or show a task of force operations",
        description="Generates a seeded cutting, drilling or combined task (the board and "
        "its timed force operations) as YAML, or prints a task file as a table.",
    )
    sub = p.add_subparsers(dest="task_command", required=True)

    gen = sub.add_parser(
        "generate",
        help="generate a random task from a seed and write it as YAML",
        description="Generates paper Task 1 (cutting), 2 (drilling) or 3 (combined) from a "
        "seed with the default parameters of bimanual.core.tasks, and writes it atomically.",
    )
    gen.add_argument("--kind", required=True, choices=TASK_KINDS, help="task kind")
    gen.add_argument("--seed", required=True, type=int, help="random seed (non-negative)")
    gen.add_argument("-o", "--output", required=True, type=Path, help="task YAML to write")
    gen.set_defaults(func=run_generate)

    show = sub.add_parser(
        "show",
        help="print a task file's operations as a table",
        description="Reads a task YAML (checked as every command checks it) and prints its "
        "board and its operations (id, kind, point, force, duration, start time) as a table.",
    )
    show.add_argument("file", type=Path, help="task YAML")
    show.set_defaults(func=run_show)


def run_generate(args) -> int:
    from ..io import check_output

    check_output(args.output)
    task = generate_task(args.kind, args.seed)
    path = save_task(task, args.output)
    print(
        f"wrote {path}: {args.kind} task, seed {args.seed}, {len(task)} operations, "
        f"{task.total_duration_s:.1f} s"
    )
    return 0


def run_show(args) -> int:
    print(task_table(load_task(args.file)))
    return 0
