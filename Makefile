# The two commands of the README. Each creates .venv when missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test venv clean bench

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# The recognizer on synthetic scenes (a table of errors against the truth),
# then the whole simulated cell: the 12 cloths of Table 1 into their boxes and
# a 13th item swapped after its model photo, which must go to the reject lane.
demo: $(STAMP)
	$(BIN)/cellctl demo --items 4
	$(BIN)/cellctl sim run --items 13 --wrong-items 13

# The suite as two pytest sessions side by side (tests/run_suite.py: the simulated-cell
# tests one at a time in one, every other test in the other).
test: $(STAMP)
	$(BIN)/lint-imports
	$(BIN)/python tests/run_suite.py

bench: $(STAMP)
	$(BIN)/python bench/recognition_speed.py
	$(BIN)/python bench/recognition_accuracy.py

clean:
	rm -rf $(VENV) build *.egg-info
