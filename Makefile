# The two commands a newcomer needs: `make run` (the farm) and `make test` (the suite);
# `make setup` is what changes the machine, `make test-fast` the unit lane alone.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup run test test-fast results-check results bench docs-results docs-figures clean lock \
	images

# The environment comes from the lock file (every package pinned, each download checked against
# its hashes), then the project itself without resolving again; `make lock` regenerates the lock
# after a change of pyproject.toml's dependencies.
$(STAMP): pyproject.toml requirements-test.lock
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (set PYTHON=...)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet --require-hashes -r requirements-test.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

lock: $(STAMP)
	$(BIN)/python -m pip install --quiet uv
	$(BIN)/uv pip compile pyproject.toml --extra test --generate-hashes --python-version 3.11 \
		--python-platform x86_64-unknown-linux-gnu -o requirements-test.lock -q
	$(BIN)/uv pip compile pyproject.toml deploy/build-system.in -c requirements-test.lock \
		--generate-hashes --python-version 3.11 --python-platform x86_64-unknown-linux-gnu \
		-o deploy/requirements.lock -q

# Everything that changes the machine is done here and nowhere else: the environment above and,
# when run as root, the Debian packages the deployment tests use (scripts/ensure_docker_compose.sh:
# docker-compose; deploy/ensure-engine.sh: what the containers need, docker.io, docker-compose,
# debootstrap). Without root it says what is missing, and the tests that need it are skipped,
# saying so. `make test` runs it first, so a fresh machine passes.
setup: $(STAMP)
	bash scripts/ensure_docker_compose.sh || true
	bash deploy/ensure-engine.sh || true

run: $(STAMP)
	$(BIN)/windfarm-apc up $(ARGS)

# pytest exits 5 when it collects no test: that is a failure here, not a pass.
test: setup
	$(BIN)/lint-imports
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -ra --durations=20 $(PYTEST_ARGS)

# The unit lane (tests/lanes.py: no process, no socket, no Zenoh session; the slow ones left
# out): about 760 tests, 62 s of CPU in one process, so about a minute on an idle machine;
# `make test` runs it with the system lane.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "unit and not slow" -q -ra --durations=10 $(PYTEST_ARGS)

# The containers' images (deploy/build-images.sh): a Debian base made with debootstrap, then
# deploy/Dockerfile on it from deploy/requirements.lock; a second run reuses both.
images:
	bash deploy/build-images.sh

# Every stored result made before a change of the code or scenarios it measures, named with the
# inputs that changed (scripts/results_check.py: a comment, a docstring or the layout does not
# count), and every README figure outside the blocks generated from stored results; exits 1 if
# there is one. Not part of `make test` yet: most stored results are stale today.
results-check: $(STAMP)
	$(BIN)/python scripts/results_check.py

# Re-run the stale results' commands (each result's provenance.json names the command that made
# it; one made before those existed, the command windfarm_apc/tools/bench/registry.py declares).
results: $(STAMP)
	$(BIN)/python scripts/results_check.py --run

# Every benchmark whose result the README shows (hours: the real-time ones run in real time);
# `make bench ARGS=--quick` runs a short form of each into a scratch folder (CI's smoke check).
bench: $(STAMP)
	$(BIN)/python scripts/results_check.py --run --all $(ARGS)

# The README's and docs/results/*.md's figures, written from the stored results.
docs-results: $(STAMP)
	$(BIN)/python scripts/docs_results.py

# Re-measure the README's turbine and farm figures (power curve, step tests, derate scan, Table 3;
# about 20 min) and check the README against them; `scripts/docs_figures.py --check` only checks.
docs-figures: $(STAMP)
	$(BIN)/python scripts/docs_figures.py

clean:
	rm -rf $(VENV) build *.egg-info
