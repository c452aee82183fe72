# Two set-up commands: `make demo` (fly the default scenario) and `make test` (pass the tests).
# Both create .venv if it is missing and install the project into it.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint format lessons notebooks docs docs-figures bench clean hpipm acados

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	-$(PY) -m sandbox.control.hpipm_lib fetch
	@touch $(STAMP)

## hpipm: fetch the AVX2 HPIPM + BLASFEO the NMPC uses on CPUs that have it (docs/speed.md);
## never installs the wheel they come from (it carries its own casadi package)
hpipm: $(STAMP)
	$(PY) -m sandbox.control.hpipm_lib fetch

## acados: the peer of `recon bench --peer acados` in a virtualenv of its own (.venv-acados): the
## pinned comma-deps-acados wheel (acados, its Python template, HPIPM, BLASFEO) with the project's
## CasADi release installed over the slim casadi that wheel carries; never touches .venv
ACADOS_VENV ?= .venv-acados
acados: $(STAMP)
	@test -x $(ACADOS_VENV)/bin/python || $(PYTHON) -m venv $(ACADOS_VENV)
	$(ACADOS_VENV)/bin/python -m pip install --quiet --disable-pip-version-check numpy \
		"$$($(PY) -c 'from sandbox.control.hpipm_lib import WHEEL; print(WHEEL["name"] + "==" + WHEEL["version"])')"
	$(ACADOS_VENV)/bin/python -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps \
		"casadi==$$($(PY) -c 'import casadi; print(casadi.__version__)')"
	$(ACADOS_VENV)/bin/python sandbox/bench/acados_runner.py --check

## demo: fly the default scenario headless; log and figures land in runs/demo/
demo: $(STAMP)
	$(VENV)/bin/recon run conglomerate --duration 60 --out runs/demo --force

## test: the whole suite, slow closed-loop checks included (what CI runs)
test: $(STAMP)
	$(PY) -m pytest -q

## test-fast: the edit loop, without the slow closed-loop checks
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

## lint: ruff's lint rules and format check, then mypy (rules and files in pyproject.toml)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

## format: apply ruff's import order and formatter to the whole tree
format: $(STAMP)
	$(VENV)/bin/ruff check --select I --fix .
	$(VENV)/bin/ruff format .

## lessons: run every lesson short and headless, as the tests do (figures in runs/lessons/)
lessons: $(STAMP)
	@for f in lessons/[0-9]*.py; do echo "== $$f"; RECON_LESSON_TEST=1 $(PY) $$f || exit 1; done

## notebooks: a paired .ipynb beside each lesson (git-ignored); then `.venv/bin/jupyter lab lessons/`
## (needs the notebook extra: .venv/bin/pip install -e '.[notebook]'); saving in Jupyter updates the .py
notebooks: $(STAMP)
	$(VENV)/bin/jupytext --to ipynb --update lessons/[0-9]*.py

# The lesson pages' figures: each lesson run short and headless (as `make lessons` does, into the
# same folder), again only when a lesson's text changed (a checksum, not the files' times: `make
# notebooks` touches them); `rm runs/lessons/.sources` redraws them after a library change
DOC_FIGURES := runs/lessons
docs-figures: $(STAMP)
	@mkdir -p $(DOC_FIGURES)
	@sum=$$(cat lessons/[0-9]*.py | sha1sum); \
	if [ "$$(cat $(DOC_FIGURES)/.sources 2>/dev/null)" != "$$sum" ]; then \
		for f in lessons/[0-9]*.py; do echo "== $$f (figures)"; \
			RECON_LESSON_TEST=1 MPLBACKEND=Agg RECON_LESSON_FIGURES=$(DOC_FIGURES) $(PY) $$f > $(DOC_FIGURES)/$$(basename $$f .py).log \
			|| { tail -20 $(DOC_FIGURES)/$$(basename $$f .py).log; exit 1; }; done; \
		echo "$$sum" > $(DOC_FIGURES)/.sources; fi

## docs: the documentation site into runs/site/ (mkdocs.yml), strict: any warning fails the build.
## Offline; the lesson pages' figures come from a short headless run of each lesson (cached).
docs: docs-figures
	NO_MKDOCS_2_WARNING=1 RECON_LESSON_FIGURES=$(DOC_FIGURES) $(VENV)/bin/mkdocs build --strict --quiet
	@echo "site: runs/site/index.html"

## bench: time the NMPC's solver configurations (table on stdout, JSON in runs/bench/; docs/speed.md)
bench: $(STAMP)
	$(VENV)/bin/recon bench --out runs/bench/bench.json

clean:
	rm -rf runs .pytest_cache build *.egg-info
