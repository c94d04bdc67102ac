# AR3L front door. `make demo` runs the main job, `make test` every test (the fuzz targets'
# smoke runs included), `make fuzz` the fuzz targets at length, `make bench` the benchmarks.
# Each first installs the Debian packages it needs (scripts/install-deps).
BUILD ?= build
BUILD_TYPE ?= Release
JOBS ?= $(shell nproc)
PYTHON := /usr/bin/python3
CMAKE_FLAGS ?=

# Fuzzing (tests/fuzz/README.md): a clang build with libFuzzer, ASan and UBSan in its own
# folder. `make fuzz` runs every target FUZZ_SECONDS (default 300 s, 5 minutes; 9 targets, 2 at
# a time: about 25 minutes), `make test` FUZZ_SMOKE_SECONDS (default 20 s: about 2 minutes),
# FUZZ_JOBS at a time (default 2); FUZZ_TARGETS="image config_text" runs only those. Each run
# prints per target its executions, exec/s and coverage (cov:, ft:) and fails on any crash.
FUZZ_BUILD ?= build-fuzz
FUZZ_SECONDS ?= 300
FUZZ_SMOKE_SECONDS ?= 20
FUZZ_JOBS ?= 2
FUZZ_TARGETS ?=

# The thread-safety check: the product's libraries and binaries built with clang and
# -Wthread-safety as errors (AR3L_THREAD_SAFETY, top-level CMakeLists.txt), Debug so it builds
# quickly; nothing is run. Part of `make test`.
TSA_BUILD ?= build-tsa

.PHONY: all deps configure build build-job test test-cpp test-python test-fuzz bench soak demo cartpole \
        format clean sanitize fuzz fuzz-deps fuzz-build fuzz-seeds thread-safety browser-deps scale-test

all: build

deps:
	@scripts/install-deps

$(BUILD)/build.ninja: CMakeLists.txt | deps
	cmake -S . -B $(BUILD) -G Ninja -DCMAKE_BUILD_TYPE=$(BUILD_TYPE) $(CMAKE_FLAGS)

configure: deps $(BUILD)/build.ninja

build: configure
	cmake --build $(BUILD) -j $(JOBS)

# What `make demo`, `make cartpole` and `make soak` run: the two servers and the Python stubs,
# not the test suites and benchmarks (those are ~40% of a full build).
JOB_TARGETS := ar3l-reward-server ar3l-labeler ar3l_proto_python
build-job: configure
	cmake --build $(BUILD) -j $(JOBS) --target $(JOB_TARGETS)

test: build
	@$(MAKE) --no-print-directory test-cpp test-python test-fuzz thread-safety

test-cpp:
	ctest --test-dir $(BUILD) --output-on-failure -j 2

# The Python client and wrappers against real servers of this build, and the fake VLM's own
# self-test.
test-python: browser-deps
	AR3L_BUILD_DIR=$(abspath $(BUILD)) $(PYTHON) -m pytest -q tests/python tests/fake_vlm

# Every fuzz target for FUZZ_SMOKE_SECONDS from its seeds (tests/fuzz/corpus/), which hold the
# inputs of the defects fixed so far: a regression fails here.
test-fuzz: fuzz-build
	tests/fuzz/run-fuzzers $(FUZZ_BUILD) $(FUZZ_SMOKE_SECONDS) $(FUZZ_JOBS) $(FUZZ_TARGETS)

fuzz: fuzz-build
	tests/fuzz/run-fuzzers $(FUZZ_BUILD) $(FUZZ_SECONDS) $(FUZZ_JOBS) $(FUZZ_TARGETS)

$(TSA_BUILD)/build.ninja: CMakeLists.txt | fuzz-deps
	cmake -S . -B $(TSA_BUILD) -G Ninja -DCMAKE_BUILD_TYPE=Debug -DAR3L_THREAD_SAFETY=ON \
	  -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++

thread-safety: fuzz-deps $(TSA_BUILD)/build.ninja
	cmake --build $(TSA_BUILD) -j $(JOBS) --target ar3l-reward-server ar3l-labeler

fuzz-deps:
	@scripts/install-deps --fuzz

browser-deps:
	@scripts/install-deps --browser

$(FUZZ_BUILD)/build.ninja: CMakeLists.txt | fuzz-deps
	cmake -S . -B $(FUZZ_BUILD) -G Ninja -DCMAKE_BUILD_TYPE=Fuzz -DAR3L_FUZZ=ON \
	  -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++

fuzz-build: fuzz-deps $(FUZZ_BUILD)/build.ninja
	cmake --build $(FUZZ_BUILD) -j $(JOBS)

# Rewrites the seeds of tests/fuzz/corpus/ (tests/fuzz/make_seeds.cc).
fuzz-seeds: fuzz-build
	cmake --build $(FUZZ_BUILD) --target fuzz_make_seeds
	ASAN_OPTIONS=detect_leaks=0 $(FUZZ_BUILD)/tests/fuzz/fuzz_make_seeds tests/fuzz/corpus

bench: build
	scripts/run-benchmarks $(BUILD)

# The soak test (not in CI): a reward server and a labeler (scripted teacher) on free loopback
# ports with a temporary database, 8 StreamRewards streams of 4 RingWorld envs for
# SOAK_MINUTES (30) minutes, the labeler SIGKILLed every 4 minutes and the server restarted
# (SIGTERM) once at mid-run. Checks: RSS flat after warm-up, no errors but the documented
# UNAVAILABLE of the restart, every label the server acknowledged in the database, p99 of the
# last third within 2x the first's; exit 1 when one fails. Figures in demo-results/soak.json.
# SOAK_ARGS=... passes more flags (tests/soak/run_soak.py --help), e.g.
# `make soak SOAK_MINUTES=4 SOAK_ARGS="--kill-every 60 --warmup 30"`.
SOAK_MINUTES ?= 30
soak: build-job
	PYTHONPATH=$(BUILD)/python:clients/python $(PYTHON) tests/soak/run_soak.py \
	  --build $(BUILD) --minutes $(SOAK_MINUTES) $(SOAK_ARGS)

# The scaled stack (docker/scale/, docs/scaling.md): 3 reward-server replicas behind nginx
# routing by ar3l-session-id, one labeler pulling from all three; 12 sessions with trainers,
# one replica SIGKILLed and restarted; as host processes (with the throughput of 3 x 3 against
# 1 x 1) and as the containers of docker/compose.scale.yaml (AR3L_SCALE_CONTAINERS=0 skips
# those). Timelines and figures in demo-results/scale-host.json, scale-containers.json.
scale-test: build-job
	cmake --build $(BUILD) -j $(JOBS) --target ar3l-cpp-trainer
	scripts/scale-test $(BUILD)

# The main job: RL on RingWorld with rewards from the AR3L service (the paper's Figure 2). A
# reward server and a labeler run on free loopback ports with a temporary database (scripted
# teacher; a real VLM with VLM=gemini|openai|anthropic, key in GEMINI_API_KEY / OPENAI_API_KEY /
# ANTHROPIC_API_KEY, optional VLM_MODEL=...), Q-learning agents learn from the service's
# absolute, relative and dual rewards (3 seeds each), and the results go to demo-results/
# (ringworld.json, ringworld.png). DEMO_ARGS=... passes more flags (run_demo.py --help).
# See examples/ringworld/README.md.
demo: build-job
	PYTHONPATH=$(BUILD)/python:clients/python $(PYTHON) examples/ringworld/run_demo.py \
	  --build $(BUILD) $(if $(VLM),--vlm $(VLM)) $(if $(VLM_MODEL),--model $(VLM_MODEL)) $(DEMO_ARGS)

# The paper's CartPole result (Table 2, Gym column): SAC agents learn to balance the pole from
# AR3L rewards of the rendered frames only, with the paper's settings (k 16, tau 0.52, 50 pairs
# and 50 reward-model updates per 1000 env steps). Reward server and labeler on free loopback
# ports with a temporary database (scripted teacher at the paper's label accuracy 0.91; a real
# VLM with VLM=... as for `make demo`); variants absolute, relative, dual, dual_potential plus
# the oracle (ground-truth reward) and random rows, 3 seeds each; the table, then
# demo-results/cartpole.json and cartpole.png. About 40 minutes on 2 cores.
# CARTPOLE_ARGS=... passes more flags (run_cartpole.py --help). See examples/cartpole/README.md.
cartpole: build-job
	PYTHONPATH=$(BUILD)/python:clients/python $(PYTHON) examples/cartpole/run_cartpole.py \
	  --build $(BUILD) $(if $(VLM),--vlm $(VLM)) $(if $(VLM_MODEL),--model $(VLM_MODEL)) $(CARTPOLE_ARGS)

# AddressSanitizer + UBSan build and test run in its own build folder.
sanitize:
	@$(MAKE) --no-print-directory test BUILD=build-asan BUILD_TYPE=Debug \
	  CMAKE_FLAGS="-DAR3L_SANITIZE=address,undefined"

format:
	clang-format -i $$(git ls-files '*.cc' '*.h')

clean:
	rm -rf $(BUILD) $(FUZZ_BUILD) $(TSA_BUILD)

# The container images (docker/Dockerfile) built with podman, the compose stack
# (docker/compose.yaml) started, an end-to-end job run against it from the host, and the
# database checked across `down`/`up`; everything torn down after. Installs podman & co. when
# missing. See docker/README.md.
.PHONY: container-test
container-test: deps
	scripts/container-test
