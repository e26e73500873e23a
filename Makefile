# The two commands of the README: `make demo` (main job) and `make test` (test-suite).
# Both run `make setup` first, which is idempotent and takes seconds once done.
.PHONY: setup demo test lint bench drake-models clean

VENV := .venv

setup:
	@bash tools/setup.sh

demo: setup
	$(VENV)/bin/mpahrl demo

test: setup lint
	$(VENV)/bin/python -m pytest -q

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: setup
	$(VENV)/bin/python bench/kinematics.py
	$(VENV)/bin/python bench/scenes.py
	$(VENV)/bin/python bench/region_goals.py  # ~10 min: brute-force Drake IK on 3 targets

drake-models: setup
	$(VENV)/bin/python tools/build_drake_fetch.py

clean:
	rm -rf $(VENV) drake_models/fetch outputs .pytest_cache
