# Two commands for a newcomer: `make demo` (set up, replay the bundled bag into the predictor,
# print a summary, write a picture) and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-fast clean bags scenes model output-ab standing-ab site-left \
	adapt-left adapt-left-live ceiling-left queues-live prior-left choice-left model-modes modes-defaults-ab eval-modes decoder-ab bench-modes \
	reference-set

setup: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: setup
	$(BIN)/recog demo --out out/demo

# two workers on the two cores; the DDS tests one after another on one of them (test/conftest.py)
test: setup
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup test

# the suite without the tests marked slow (processes, DDS, colcon, the bench)
test-fast: setup
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup -m "not slow" test

clean:
	rm -rf out build install log

bags: setup
	rm -rf out/bag_scenes bags/sumo_*_s100
	for family in roundabout intersection merge; do \
	  $(BIN)/recog synth --family $$family --seed 100 --minutes 2 --out out/bag_scenes || exit 1; done
	for scene in Roundabout Intersection Merging; do \
	  lower=$$(echo $$scene | tr A-Z a-z); \
	  $(BIN)/recog bag --root out/bag_scenes --scenario SUMO_$${scene}_s100 --file 0 \
	      --duration 90 --out bags/sumo_$${lower}_s100 || exit 1; done

# The packaged model and the ablation table (docs/model.md): scenes -> samples -> train -> eval.
TRAIN_SEEDS := 1 2 3 4 5 6 7 8 9 10 11 12
# an intersection carries about a third of a roundabout's cars: 24 more recordings give the
# turns about as many training samples as the roundabouts (docs/model.md, "Data")
INTERSECTION_TRAIN_SEEDS := $(TRAIN_SEEDS) $(shell seq 13 36)
EVAL_SEEDS := 101 102
TRAIN_FLAGS := --epochs 8 --seed 0
scenes: setup
	for family in roundabout intersection merge; do \
	  seeds="$(TRAIN_SEEDS)"; test $$family != intersection || seeds="$(INTERSECTION_TRAIN_SEEDS)"; \
	  $(BIN)/recog synth --family $$family --seed $$seeds --minutes 3 --out data/sumo_train || exit 1; \
	  $(BIN)/recog synth --family $$family --seed $(EVAL_SEEDS) --minutes 3 --out data/sumo_eval || exit 1; done
	$(BIN)/recog dataset --root data/sumo_train --th 30 --tf 50 --stride 0.5 --out data/train_th30_tf50
	$(BIN)/recog dataset --root data/sumo_eval --th 30 --tf 50 --stride 1.0 --out data/eval_th30_tf50

model: setup
	$(BIN)/recog train --data data/train_th30_tf50 --variant GH $(TRAIN_FLAGS) --out out/models/GH.pt
	$(BIN)/recog train --data data/train_th30_tf50 --variant GR $(TRAIN_FLAGS) --out out/models/GR.pt
	$(BIN)/recog train --data data/train_th30_tf50 --variant R $(TRAIN_FLAGS) --out out/models/R.pt
	cp out/models/GH.pt recog_ros/model/packaged/recog_gh_gru_gat_d4_th30_tf50.pt
	cp out/models/GR.pt recog_ros/model/packaged/recog_gr_gru_gat_d4_th30_tf50.pt
	$(BIN)/recog eval --data data/eval_th30_tf50 --checkpoint out/models/GH.pt out/models/GR.pt out/models/R.pt \
	    --out out/eval/ablation --json out/eval/ablation.json

# The six-mode models (docs/model.md): `recog train --modes 6` from the packaged single-path
# models, which runs the stages of learning.stages.MODE_STAGES (4 epochs of winner-takes-all on
# ADE + the scores' cross-entropy + the most likely mode's ADE; 3 at half the learning rate with
# the end point in the winner's error and lone cruising cars; 1 at an eighth with the most
# likely mode's ADE weighed twice), each stage's checkpoint beside the last, and fits the
# temperature on the validation recordings after each.
PACKAGED_DIR := recog_ros/model/packaged
model-modes: setup
	for v in gh gr; do \
	  $(BIN)/recog train --data data/train_th30_tf50 --init $(PACKAGED_DIR)/recog_$${v}_gru_gat_d4_th30_tf50.pt \
	      --modes 6 --seed 0 --out out/models/$${v}_k6.pt || exit 1; \
	  cp out/models/$${v}_k6.pt $(PACKAGED_DIR)/recog_$${v}_k6_gru_gat_d4_th30_tf50.pt; done
	$(MAKE) eval-modes

# `recog train --modes 6` with no other flag against one path, both from scratch on the same
# subset and seed (docs/model.md): the staged default (its first stage, out/models/
# ab_k6_defaults.one_path.pt, is the one path of --epochs 3), the one-stage schedule with the
# K > 1 defaults and with them switched off, and one path trained as many epochs as the staged
# default in all
MODES_AB_FLAGS := --max-samples 30000 --seed 0
modes-defaults-ab: setup
	$(BIN)/recog train --data data/train_th30_tf50 --modes 6 --epochs 3 $(MODES_AB_FLAGS) \
	    --out out/models/ab_k6_defaults.pt
	$(BIN)/recog train --data data/train_th30_tf50 --modes 6 --mode-schedule one --epochs 3 \
	    $(MODES_AB_FLAGS) --out out/models/ab_k6_one_stage.pt
	$(BIN)/recog train --data data/train_th30_tf50 --modes 6 --mode-schedule one --epochs 3 \
	    --top-mode-weight 0 --endpoint-weight 0 --cruise-share 0 $(MODES_AB_FLAGS) \
	    --out out/models/ab_k6_plain.pt
	$(BIN)/recog train --data data/train_th30_tf50 --epochs 11 $(MODES_AB_FLAGS) \
	    --out out/models/ab_single_11.pt
	$(BIN)/recog eval --data data/eval_th30_tf50 --checkpoint out/models/ab_k6_defaults.one_path.pt \
	    out/models/ab_k6_defaults.pt out/models/ab_k6_one_stage.pt out/models/ab_k6_plain.pt \
	    out/models/ab_single_11.pt --out out/eval/modes_defaults_ab --json out/eval/modes_defaults_ab.json

eval-modes: setup
	$(BIN)/recog eval --data data/eval_th30_tf50 --checkpoint $(PACKAGED_DIR)/recog_gh_gru_gat_d4_th30_tf50.pt \
	    $(PACKAGED_DIR)/recog_gh_k6_gru_gat_d4_th30_tf50.pt $(PACKAGED_DIR)/recog_gr_gru_gat_d4_th30_tf50.pt \
	    $(PACKAGED_DIR)/recog_gr_k6_gru_gat_d4_th30_tf50.pt --out out/eval/modes --json out/eval/modes.json

# The A/B of the K-mode decoders (docs/model.md): the same start, loss, subset and epoch, the
# heads decoder against the mode-embedding one (K x B decoder rows), scored on the held-out seeds
decoder-ab: setup
	for decoder in heads embedding; do \
	  $(BIN)/recog train --data data/train_th30_tf50 --init $(PACKAGED_DIR)/recog_gh_gru_gat_d4_th30_tf50.pt \
	      --modes 6 --mode-schedule one --top-mode-weight 1 --endpoint-weight 0 --cruise-share 0 \
	      --epochs 1 --seed 0 \
	      --max-samples 20000 --mode-decoder $$decoder --out out/models/GH_k6_$$decoder.pt || exit 1; done
	$(BIN)/recog eval --data data/eval_th30_tf50 --checkpoint out/models/GH_k6_heads.pt \
	    out/models/GH_k6_embedding.pt --out out/eval/decoder_ab --json out/eval/decoder_ab.json

# the default six-mode GH against the single path in one bench run, taking turns tick by tick
# (docs/benchmarks.md)
bench-modes: setup
	$(BIN)/recog bench --vehicles 50,200 --ticks 100 --naive-ticks 0 \
	    --checkpoint $(PACKAGED_DIR)/recog_gh_gru_gat_d4_th30_tf50.pt \
	    --compare-modes $(PACKAGED_DIR)/recog_gh_k6_gru_gat_d4_th30_tf50.pt \
	    --json out/bench/modes.json

# The A/B of the decoder output (docs/model.md): GH trained on the paper's plain positions against
# the packaged offset-from-constant-velocity form, same data, schedule and augmentations.
output-ab: setup
	$(BIN)/recog train --data data/train_th30_tf50 --variant GH --output positions $(TRAIN_FLAGS) \
	    --out out/models/GH_positions.pt
	$(BIN)/recog eval --data data/eval_th30_tf50 --checkpoint out/models/GH.pt \
	    out/models/GH_positions.pt --out out/eval/output_ab --json out/eval/output_ab.json

# The A/B of the standing-car augmentation (docs/model.md): GH trained without it, same else.
standing-ab: setup
	$(BIN)/recog train --data data/train_th30_tf50 --variant GH --standing-share 0 $(TRAIN_FLAGS) \
	    --out out/models/GH_no_standing.pt
	$(BIN)/recog eval --data data/eval_th30_tf50 --checkpoint out/models/GH.pt \
	    out/models/GH_no_standing.pt --out out/eval/standing_ab --json out/eval/standing_ab.json

# Site adaptation on a world the packaged models never saw (docs/adaptation.md): the three families
# at seed 300, 10 minutes each, mirrored so that traffic keeps left; recog adapt fine-tunes the
# packaged GH on them and scores the last 20 % of each recording before and after.
site-left: setup
	for family in roundabout intersection merge; do \
	  $(BIN)/recog synth --family $$family --seed 300 --minutes 10 --out data/site_base || exit 1; done
	$(BIN)/recog mirror --root data/site_base --out data/site_left
	$(BIN)/recog synth --family roundabout --seed 301 --minutes 16 --out data/live_base
	$(BIN)/recog mirror --root data/live_base --out data/live_left
	$(BIN)/recog bag --root data/live_left --scenario SUMO_Roundabout_s301 --file 0 \
	    --duration 900 --out data/bags/left_roundabout_s301_15min

adapt-left: site-left
	$(BIN)/recog adapt --root data/site_left --out out/adapt/left_gh.pt --json out/adapt/left_gh.json

# the node learning the left-hand roundabout live: 15 minutes at 1x, adaptation on and off
adapt-left-live: site-left
	$(BIN)/recog demo --rate 1 --bag data/bags/left_roundabout_s301_15min --out out/live_left_adapt
	$(BIN)/recog demo --frozen --rate 1 --bag data/bags/left_roundabout_s301_15min --out out/live_left_zero
	$(BIN)/recog plot --summaries out/live_left_adapt/summary.json out/live_left_zero/summary.json \
	    --out docs/figures/live_left.png

# the offline ceiling of the same replay (docs/adaptation.md): the packaged model fine-tuned on its
# first ten minutes, run frozen through the node on its last five
ceiling-left: site-left
	$(BIN)/recog adapt --bag data/bags/left_roundabout_s301_15min --held-out 0.333 --epochs 8 \
	    --out out/ceiling/left.pt --json out/ceiling/left.json
	$(BIN)/recog bag --root data/live_left --scenario SUMO_Roundabout_s301 --file 0 --start 600 \
	    --duration 300 --out data/bags/left_roundabout_s301_last5
	$(BIN)/recog demo --frozen --rate 1 --checkpoint out/ceiling/left.pt \
	    --bag data/bags/left_roundabout_s301_last5 --out out/ceiling_live

# a world where learning may not help (docs/adaptation.md): a roundabout at twice its calibrated
# demand, queues at the entries; 9 minutes at 1x learning and frozen
queues-live: setup
	$(BIN)/recog synth --family roundabout --seed 305 --minutes 10 --demand-factor 2 --out data/queues
	$(BIN)/recog bag --root data/queues --scenario SUMO_Roundabout_s305 --file 0 --duration 540 \
	    --out data/bags/queues_roundabout_s305_9min
	$(BIN)/recog demo --rate 1 --bag data/bags/queues_roundabout_s305_9min --out out/queues_learn
	$(BIN)/recog demo --frozen --rate 1 --bag data/bags/queues_roundabout_s305_9min \
	    --out out/queues_frozen

# the prior (docs/adaptation.md): an adaptation_dir that has learnt three other left-hand worlds
# (seed 302 of each family, 5 minutes each at 1.5x) gives the 15-minute roundabout its start;
# compare with out/live_left_adapt (a fresh adaptation_dir, adapt-left-live)
prior-left: site-left
	$(BIN)/recog synth --family roundabout --seed 303 304 306 --minutes 6 --out data/prior_rb_base
	$(BIN)/recog mirror --root data/prior_rb_base --out data/prior_rb_left
	rm -rf out/prior_left out/prior_fresh
	# three other left-hand roundabouts learnt one after the other, 6 minutes each at 1x: each
	# builds the next site's prior once it stored 2,000 samples
	for seed in 303 304 306; do \
	  rm -rf data/bags/left_Roundabout_s$${seed}_6min; \
	  $(BIN)/recog bag --root data/prior_rb_left --scenario SUMO_Roundabout_s$$seed --file 0 \
	      --duration 360 --out data/bags/left_Roundabout_s$${seed}_6min || exit 1; \
	  $(BIN)/recog demo --rate 1 --bag data/bags/left_Roundabout_s$${seed}_6min \
	      --adaptation-dir out/prior_left/adaptation --out out/prior_left/s$$seed || exit 1; done
	$(BIN)/recog sites out/prior_left/adaptation > out/prior_left/sites_before.json
	cp $$(ls out/prior_left/adaptation/priors/*.pt | tail -1) out/prior_left/start_prior.pt
	$(BIN)/recog demo --rate 1 --bag data/bags/left_roundabout_s301_15min \
	    --adaptation-dir out/prior_left/adaptation --out out/prior_left/live_left
	# the same replay into a fresh adaptation_dir
	$(BIN)/recog demo --rate 1 --bag data/bags/left_roundabout_s301_15min \
	    --adaptation-dir out/prior_fresh/adaptation --out out/prior_fresh/live_left
	$(BIN)/recog dataset --root data/live_left --th 30 --tf 50 --stride 1.0 --out data/live_left_th30_tf50
	$(BIN)/recog eval --data data/live_left_th30_tf50 --checkpoint \
	    recog_ros/model/packaged/recog_gh_k6_gru_gat_d4_th30_tf50.pt \
	    out/prior_left/start_prior.pt --out out/eval/prior_left

# the live model choice where the map misleads (docs/adaptation.md): the mirrored intersection of
# seed 300, 5 minutes at 1x with the default node (adaptation off)
choice-left: setup
	$(BIN)/recog synth --family intersection --seed 300 --minutes 6 --out data/choice_base
	$(BIN)/recog mirror --root data/choice_base --out data/choice_left
	$(BIN)/recog bag --root data/choice_left --scenario SUMO_Intersection_s300 --file 0 \
	    --duration 300 --out data/bags/left_intersection_s300_5min
	$(BIN)/recog demo --rate 1 --bag data/bags/left_intersection_s300_5min --out out/choice_left_int

# The reference set live adaptation holds every candidate to (docs/adaptation.md): 60 samples of
# each held-out scene (seeds 101-102), spread in time; written into the package
reference-set: setup
	$(BIN)/python -m recog_ros.learning.reference --data data/eval_th30_tf50 \
	    --out $(PACKAGED_DIR)/reference_th30_tf50
