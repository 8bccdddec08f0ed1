# npr-mi: `make demo` and `make test` bootstrap everything they need (idempotent).
SHELL := /bin/bash
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export DRJIT_CACHE_DIR ?= $(HOME)/.drjit
# loadgroup: a module marked xdist_group builds its module fixtures on one worker only
PYTEST_ARGS ?= -n 2 --dist loadgroup

.PHONY: demo test setup llvm chromium bench clean

setup: llvm chromium $(STAMP)

# $(call apt_need,TEST,PACKAGE,WHY): apt-get install PACKAGE unless the shell test TEST holds.
define apt_need
	@if $(1); then \
	  true; \
	elif command -v apt-get >/dev/null 2>&1; then \
	  echo "installing $(2) ($(3))"; \
	  SUDO=; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $(2) >/dev/null; \
	else \
	  echo "warning: no apt-get; install $(2) by hand ($(3))"; \
	fi
endef

# Dr.Jit 1.5 aborts with LLVM < 16 ("Cannot select ... fminimum"); install LLVM 19 where needed
# (or point Dr.Jit at LLVM >= 16 with DRJIT_LIBLLVM_PATH).
llvm:
	$(call apt_need,ls /usr/lib/*/libLLVM-19.so* /usr/lib/*/libLLVM.so.19* >/dev/null 2>&1 || [ -n "$$DRJIT_LIBLLVM_PATH" ],libllvm19,Dr.Jit needs LLVM >= 16)

# The viewer's browser test drives Debian's Chromium with Playwright (whose own browser download is not used).
chromium:
	$(call apt_need,[ -x /usr/bin/chromium ],chromium,the browser test of npr-mi view)

# Tested versions from constraints.txt (pyproject.toml keeps the lower bounds); reruns only when either changes.
$(STAMP): pyproject.toml constraints.txt
	@[ -x $(VPY) ] || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -c constraints.txt -e '.[dev]'
	$(VPY) -c "import drjit as dr; v = dr.detail.llvm_version(); assert v[0] >= 16, f'Dr.Jit loaded LLVM {v}; need >= 16'"
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/npr-mi demo --out out/demo

test: setup
	$(VPY) -m pytest $(PYTEST_ARGS)

bench: setup
	for b in benchmarks/*.py; do $(VPY) $$b || exit 1; done

clean:
	rm -rf out .pytest_cache
