"""Limits on the size of inputs: larger ones are refused before any work, with an error
naming the file and the limit (exit code 2 from the command line).

They are far above what the paper's tasks need (a combined task has 14-26 operations and
a 5 KB file) and keep the work a file can ask for within a few gigabytes and minutes:
planning grows about linearly with the number of operations (here, without the motion
check: 81 operations took 56 s and 0.8 GB, 170 operations 129 s and 1.4 GB).
"""

MAX_OPERATIONS = 200
"""Operations in one task."""

MAX_TASK_FILE_BYTES = 1 << 20
"""Size of a task file (1 MiB; a 200-operation task file takes about 60 KB)."""

MAX_PLAN_FILE_BYTES = 16 << 20
"""Size of a plan file (16 MiB; joint paths make the baselines' plans the largest: the
minimal-regrasp plan of the combined task, seed 0, has 1,401 path samples in 0.6 MB. A
16 MiB file of the smallest JSON values takes about 450 MB to parse)."""

MAX_SCENARIO_FILE_BYTES = 1 << 20
"""Size of a scenario file (1 MiB)."""

MAX_YAML_NODES = 50_000
"""Values (scalars, lists, mappings) of a YAML file, or of the task in a plan file, with
every alias expanded: a YAML "billion laughs" file of nested aliases is refused from its
structure, before it is expanded (a 200-operation task has about 5,000). The scalars'
characters, aliases expanded, may not exceed the file's size limit either."""

MAX_NESTING = 32
"""Nesting depth of lists and mappings in a task's or scenario's YAML (the task format
needs 5)."""
