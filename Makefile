# The two commands of the README: `make demo` (the main job) and `make test`.
# Both create .venv and install what they need on first use.
VENV ?= .venv
STAMP := $(VENV)/.voxpose-installed

.PHONY: demo test setup bench clean-venv

$(STAMP): pyproject.toml scripts/bootstrap.sh scripts/build_msgs.sh $(wildcard msgs_schema/msg/*.msg)
	bash scripts/bootstrap.sh $(VENV)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/voxpose demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q tests

bench: $(STAMP)
	$(VENV)/bin/python bench/bench_geometry.py

clean-venv:
	rm -rf $(VENV)
