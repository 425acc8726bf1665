# Set-up is part of every target: `make demo` and `make test` work on a fresh clone.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Reinstall only when the package metadata changes.
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

# The main job: the combined task (3 cuts + 2 drills, seed 0), planned and simulated.
# simulate exits 1 when the run fails its checks; its files are written all the same, so
# the demo then ends with a note, not a make error (README "Status").
demo: $(STAMP)
	$(VENV)/bin/bimanual task generate --kind combined --seed 0 -o out/demo_task.yaml
	$(VENV)/bin/bimanual simulate out/demo_task.yaml --seed 0 -o out/demo_metrics.json \
		--plan-out out/demo_plan.json --log out/demo_run.npz --html out/demo_replay.html \
		|| { code=$$?; [ $$code -eq 1 ] || exit $$code; \
		     echo "demo: the run failed its checks (exit 1); out/demo_metrics.json says why"; }

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: lint
	$(VENV)/bin/pytest -q

# The fast tier only (the tests not marked slow): about a minute.
test-fast: lint
	$(VENV)/bin/pytest -q -m "not slow"

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
