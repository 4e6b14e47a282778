# carbc — `make help` lists the targets. Every target installs the project first
# (idempotently), so a fresh clone needs no separate set-up step.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
ARGS ?=

.DEFAULT_GOAL := help
.PHONY: help install train dagger improve teach correct sweep evaluate report demos test test-slow lint format expert-score bench lock clean

help: ## List the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-14s %s\n", $$1, $$2}'

install: $(STAMP) ## Create .venv and install carbc editable with dev extras (idempotent)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[dev]'
	touch $(STAMP)

train: $(STAMP) ## Train the default policy (collects demos if needed) and print its leaderboard score (ARGS=overrides)
	$(PY) -m carbc.train $(ARGS)

dagger: $(STAMP) ## DAgger with the scripted expert: rounds of mixture rollouts, expert labels, retraining (ARGS=overrides)
	$(PY) -m carbc.dagger $(ARGS)

improve: $(STAMP) ## A run improves itself with the env's reward (RUN=<run dir>; default: self-imitation, conf/improve/) into a run of its own
	@test -n "$(RUN)" || { echo "error: give RUN=<run directory>, e.g. make improve RUN=experiments/train/<date>_<time>" >&2; exit 2; }
	$(PY) -m carbc.improve "run_dir=$(RUN)" $(ARGS)

teach: $(STAMP) ## Drive CarRacing yourself (arrows; TAB save, SPACE new track, ESC quit) into experiments/demos/<name>/ (ARGS=overrides)
	$(PY) -m carbc.teach $(ARGS)

correct: $(STAMP) ## A run's policy drives, you take over with the arrows (RUN=<run dir>); takeovers go to experiments/demos/corrections/
	@test -n "$(RUN)" || { echo "error: give RUN=<run directory>, e.g. make correct RUN=experiments/train/<date>_<time>" >&2; exit 2; }
	$(PY) -m carbc.teach mode=correct "run_dir=$(RUN)" $(ARGS)

sweep: $(STAMP) ## The default sweep: the 4 heads x {none, mirror} augmentation, then report.md/png in its sweep dir (ARGS=overrides)
	$(PY) -m carbc.train -m experiment=heads_sweep $(ARGS)

evaluate: $(STAMP) ## Leaderboard + 100-seed benchmark of a run, vs the expert, with plots and videos: make evaluate RUN=<run dir> [ARGS=...]
	@test -n "$(RUN)" || { echo "error: give RUN=<run directory>, e.g. make evaluate RUN=experiments/train/<date>_<time>" >&2; exit 2; }
	$(PY) -m carbc.evaluate policy=run "run_dir=$(RUN)" $(ARGS)

report: $(STAMP) ## Markdown table + bar plot over run directories: make report RUNS="<dirs or globs>"
	@test -n "$(RUNS)" || { echo "error: give RUNS=<run or sweep directories, or globs>, e.g. make report RUNS=experiments/train" >&2; exit 2; }
	$(PY) -m carbc.report $(RUNS) $(ARGS)

demos: $(STAMP) ## Record expert demonstrations into experiments/demos/<name>/ (ARGS=hydra overrides)
	$(PY) -m carbc.collect $(ARGS)

test: $(STAMP) ## Run the default test suite (minutes; excludes the tests marked `slow`)
	$(PY) -m pytest $(ARGS)

test-slow: $(STAMP) ## Run the tests marked `slow` (the ones `make test` leaves out)
	$(PY) -m pytest -m slow $(ARGS)

lint: $(STAMP) ## ruff: lint rules and the format check (configured in pyproject.toml)
	$(VENV)/bin/ruff check carbc tests
	$(VENV)/bin/ruff format --check carbc tests

format: $(STAMP) ## ruff: fix what can be fixed and format the tree
	$(VENV)/bin/ruff check --fix carbc tests
	$(VENV)/bin/ruff format carbc tests

expert-score: $(STAMP) ## Score the scripted expert: course leaderboard (600 steps) + 20 held-out seeds (1000 steps)
	$(PY) -m carbc.evaluate policy=expert protocol=leaderboard protocol@benchmark=expert_check video.episodes=[] $(ARGS)

lock: $(STAMP) ## Rewrite constraints.txt from the installed environment
	{ head -2 constraints.txt; $(PY) -m pip freeze --exclude-editable | sed 's/+cpu//'; } > constraints.tmp && mv constraints.tmp constraints.txt

clean: ## Remove the virtual environment and caches (keeps experiments/)
	rm -rf $(VENV) .pytest_cache carbc.egg-info

bench: $(STAMP) ## Speed and size ratios side by side in one run (env, worker scaling vs plain gymnasium, training, memory, inference) -> experiments/bench/bench.json
	$(PY) -m carbc.bench $(ARGS)
