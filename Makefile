# Mirror Touch — main entry points.  `make demo`, `make run` and `make test` work on a fresh
# Debian 12 machine: each starts with scripts/bootstrap.sh (idempotent, fast when
# nothing changed).

SHELL       := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c

VENV        := .venv
PY          := $(VENV)/bin/python
MTNET       := $(VENV)/bin/mtnet
QUICKSTART  := data/quickstart
PYTEST_ARGS ?=

.PHONY: bootstrap demo run test bench clean distclean help
.DEFAULT_GOAL := help

help:
	@echo "make demo       bootstrap, start the browser demo (mtnet demo) on http://127.0.0.1:8000/"
	@echo "make run        bootstrap, generate a small synthetic dataset in $(QUICKSTART), show info and preview"
	@echo "make test       bootstrap, run the test suite (PYTEST_ARGS='...' passes options to pytest)"
	@echo "make bench      bootstrap, run the benchmarks (python -m benchmarks)"
	@echo "make docker-test  as root: build docker/Dockerfile and run it here, behind nginx and Caddy (docs/deploy.md)"
	@echo "make clean      remove build outputs, caches, test screenshots and $(QUICKSTART) (not server-data/: the demo's jobs)"
	@echo "make distclean  clean, and remove $(VENV)"

bootstrap:
	@bash scripts/bootstrap.sh

demo: bootstrap
	$(MTNET) demo

run: bootstrap
	$(MTNET) data generate --out $(QUICKSTART) --episodes 24 --hand-sequences 6 --seed 0
	$(MTNET) data info $(QUICKSTART)
	$(MTNET) data preview $(QUICKSTART)

# pytest exits 5 when it collected no tests: that is a failure here too.
test: bootstrap
	@rc=0; $(PY) -m pytest $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests (exit 5) - failing" >&2; fi; \
	exit $$rc

bench: bootstrap
	$(PY) -m benchmarks

# Not part of `make test` / CI: it needs root, several GB of disk and minutes (docs/deploy.md).
.PHONY: docker-test
docker-test: bootstrap
	bash scripts/test_docker.sh

clean:
	rm -rf build dist .pytest_cache .hypothesis test-output $(QUICKSTART)
	find . -path ./$(VENV) -prune -o \( -name __pycache__ -o -name '*.egg-info' \) -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
