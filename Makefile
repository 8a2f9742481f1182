# skytool: `make demo` sets up and renders the demo; `make test` sets up and runs the tests.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out/demo
BENCH_FIT_SECONDS ?= 60
# The labelled synthetic set of cloud classification (rendered once, about 40 minutes on 2 cores).
SYNTH  ?= out/synth

# Demo: a day of skies over Cairo on the June solstice (Egypt keeps UTC+3 in summer).
DEMO_LAT   := 30.0444
DEMO_LON   := 31.2357
DEMO_TIMES := 2026-06-21T05:00+03:00/2026-06-21T20:00+03:00/PT1H
DEMO_NOON  := 2026-06-21T12:00+03:00
DEMO_CLOUDY_TIMES := 2026-06-21T07:00+03:00/2026-06-21T19:00+03:00/PT6H
# Cloud reconstruction: the Kloofendal capture (Roodepoort, South Africa, UTC+2), relit on a summer day.
KLOOF_LAT   := -26.06
KLOOF_LON   := 27.87
KLOOF_TIMES := 2026-12-21T07:00+02:00/2026-12-21T17:00+02:00/PT5H
DEMO_QUALITY ?= default
# The real captures of the reconstruction bench: the project's reference set where it lies beside the
# clone, else the one capture that ships in data_samples/ (so that make bench runs from any clone).
CAPTURES ?= $(if $(wildcard ../shared/datasets/hdr_skies/*.hdr),../shared/datasets/hdr_skies,data_samples)

.PHONY: setup demo test test-fast lint format bench peer-setup classify-data classifier clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: setup
	mkdir -p $(OUT)
	$(BIN)/skytool render-envmap --model hosek --time $(DEMO_TIMES) --lat $(DEMO_LAT) --lon $(DEMO_LON) \
		--width 1024 --ground lambert -o $(OUT)/cairo_hosek_##.exr --preview $(OUT)/cairo_hosek_##.png --exposure series -v
	$(BIN)/skytool render-envmap --model preetham --time $(DEMO_TIMES) --lat $(DEMO_LAT) --lon $(DEMO_LON) \
		--width 1024 --ground lambert -o $(OUT)/cairo_preetham_##.exr --preview $(OUT)/cairo_preetham_##.png
	$(BIN)/skytool render-envmap --model hosek --time $(DEMO_NOON) --lat $(DEMO_LAT) --lon $(DEMO_LON) \
		--projection fisheye --width 1024 -o $(OUT)/cairo_noon_fisheye.exr --preview $(OUT)/cairo_noon_fisheye.png
	$(BIN)/skytool info $(OUT)/cairo_noon_fisheye.exr
	# The neural sky: a quick fit to Hosek, exported to ONNX, rendering the same day.
	$(BIN)/skytool fit-sky --source hosek --quick --no-progress -o $(OUT)/neural_quick.npz
	$(BIN)/skytool export-onnx $(OUT)/neural_quick.npz -o $(OUT)/neural_quick.onnx
	$(BIN)/skytool render-envmap --model $(OUT)/neural_quick.onnx --time $(DEMO_TIMES) --lat $(DEMO_LAT) \
		--lon $(DEMO_LON) --width 1024 --ground lambert -o $(OUT)/cairo_neural_##.exr --preview $(OUT)/cairo_neural_##.png
	# Clouds: procedural cumulus under cirrus, path-traced over the curved Earth at three times of the day,
	# and a labelled fisheye (the synthetic training data of cloud classification).
	$(BIN)/skytool make-clouds --type cumulus --coverage 0.35 --seed 1 -o $(OUT)/cumulus.npz
	$(BIN)/skytool make-clouds --type cirrus --coverage 0.5 --seed 1 -o $(OUT)/cirrus.npz
	# Denoised (Intel Open Image Denoise; the unbiased image stays in the EXR as unbiased.R/G/B).
	$(BIN)/skytool render-envmap --scene data_samples/cloudy_scene.toml -o $(OUT)/cloudy_scene.exr \
		--preview $(OUT)/cloudy_scene.png -v
	$(BIN)/skytool render-envmap --scene data_samples/cloudy_scene.toml --time $(DEMO_CLOUDY_TIMES) --lat $(DEMO_LAT) \
		--lon $(DEMO_LON) -o $(OUT)/cairo_cloudy_##.exr --preview $(OUT)/cairo_cloudy_##.png \
		--exposure series -v
	$(BIN)/skytool render-envmap --scene data_samples/cloudy_scene.toml --projection fisheye --width 512 --spp 8 \
		-o $(OUT)/cloudy_fisheye.exr --preview $(OUT)/cloudy_fisheye.png -v
	# Cloud classification with the shipped classifier: two held-out synthetic skies (scored against
	# their label channels) and a real capture (Poly Haven, CC0).
	$(BIN)/skytool classify data_samples/sky_fisheye_cumulus.exr -c data_samples/classifier.npz \
		-o $(OUT)/labels_fisheye.npz --preview $(OUT)/labels_fisheye.png
	$(BIN)/skytool classify data_samples/sky_latlong_stratocumulus.exr -c data_samples/classifier.npz \
		-o $(OUT)/labels_latlong.npz --preview $(OUT)/labels_latlong.png
	$(BIN)/skytool classify data_samples/kloofendal_48d_partly_cloudy_puresky_1k.hdr -c data_samples/classifier.npz \
		-o $(OUT)/labels_kloofendal.npz --preview $(OUT)/labels_kloofendal.png
	$(BIN)/skytool classify evaluate data_samples/sky_*.exr -c data_samples/classifier.npz --no-progress
	# 3D clouds from the real capture (sun detected in the image), relit over its place at three other
	# times of the day; previews: the capture | the re-rendering | the labels, and the relit skies.
	$(BIN)/skytool reconstruct-clouds data_samples/kloofendal_48d_partly_cloudy_puresky_1k.hdr \
		--labels $(OUT)/labels_kloofendal.npz -o $(OUT)/clouds_kloofendal.npz --quality $(DEMO_QUALITY) \
		--preview $(OUT)/reconstruct_kloofendal.png --json $(OUT)/reconstruct_kloofendal.json --no-progress > /dev/null
	$(BIN)/skytool render-envmap --clouds $(OUT)/clouds_kloofendal.npz --time $(KLOOF_TIMES) --lat $(KLOOF_LAT) \
		--lon $(KLOOF_LON) --width 512 --spp 16 --denoise --ground lambert -o $(OUT)/kloofendal_relit_##.exr \
		--preview $(OUT)/kloofendal_relit_##.png -v
	@echo "demo outputs in $(OUT)/"

# The tests install libllvm19 where they can (root and apt-get), so that the Mitsuba peer runs its llvm
# variant; elsewhere they run Mitsuba's scalar variant and skip the volume peer.
test: peer-setup
	$(BIN)/pytest

test-fast: setup
	$(BIN)/pytest -m "not slow"

lint: setup
	$(BIN)/ruff check skytool tests
	$(BIN)/ruff format --check skytool tests
	$(BIN)/mypy skytool
	$(BIN)/lint-imports

format: setup
	$(BIN)/ruff format skytool tests
	$(BIN)/ruff check --fix skytool tests

# Mitsuba's LLVM variants need libllvm19; without it the benchmark skips Mitsuba's timing.
peer-setup: setup
	-@command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ] && \
		(apt-get install -y -qq libllvm19 >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq libllvm19)) \
		>/dev/null 2>&1 || echo "libllvm19 not installed: Mitsuba runs its scalar variants only"

bench: peer-setup classify-data
	mkdir -p $(OUT)
	$(BIN)/skytool bench envmap
	$(BIN)/skytool bench units
	$(BIN)/skytool bench archive --keep $(OUT)/bench_archive
	$(BIN)/skytool bench sky --budget $(BENCH_FIT_SECONDS) --plot $(OUT)/bench_neural.png
	$(BIN)/skytool bench clouds --plot $(OUT)/bench_clouds.png
	$(BIN)/skytool bench classify --data $(SYNTH) --plot $(OUT)/bench_classify.png \
		--captures $(CAPTURES) --labels tests/data/labels/hdr_skies
	$(BIN)/skytool bench reconstruct --scenes cumulus,stratocumulus,cirrus --presets draft,default,high \
		--captures $(CAPTURES) --plot $(OUT)/bench_reconstruct.png

# The labelled synthetic set (train and test splits, disjoint by seed and sun elevation), and the
# classifier shipped in data_samples/: its representative vectors are kept (a fit of an earlier
# release; README, "Cloud classification"), and its sun stage is refitted on the training split.
classify-data: $(SYNTH)/test_manifest.json

$(SYNTH)/test_manifest.json: $(STAMP)
	$(BIN)/skytool classify synth -o $(SYNTH) --split train --count 120 --resume
	$(BIN)/skytool classify synth -o $(SYNTH) --split test --count 50 --resume

classifier: classify-data
	$(BIN)/skytool classify fit $(SYNTH)/train_*.exr --base data_samples/classifier.npz -o data_samples/classifier.npz
	$(BIN)/skytool classify evaluate $(SYNTH)/test_*.exr -c data_samples/classifier.npz

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
