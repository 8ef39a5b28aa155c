# The demo pipeline, driven by files: a rerun redoes only what changed, and independent
# captures run in parallel (the Makefile calls this with -j2 unless given a -j).
# Called from the Makefile with T3D (the turbid3d executable), OUT, RIG and SCENE.
#
#   simulate  -> OUT/sim/{calibration/pose_NN, scan_ntuN, calibration_true.yaml}
#   calibrate -> OUT/cal/calibration.yaml          (estimated from the simulated board poses)
#   scan (in the depth gate) -> triangulate -> crosscheck, per NTU
#                                                  -> OUT/res/ntuN/{peaks,points,crosscheck}.h5
#   evaluate  -> OUT/eval/{table.txt,metrics.json,metrics.csv,figures/}
NTUS    ?= 0.3 1.4 3.3 6 8
REF_NTU ?= 0
POSES   ?= 12
SIMJOBS ?= 1
SIM     := $(OUT)/sim
CAL     := $(OUT)/cal/calibration.yaml
ALL_NTU := $(REF_NTU) $(NTUS)
XCHECKS := $(foreach n,$(NTUS),$(OUT)/res/ntu$(n)/crosscheck.h5)
TRUTHS  := $(foreach n,$(ALL_NTU),$(SIM)/scan_ntu$(n)/truth.h5)
# Every file of the chain is named here, so none is an intermediate that make would take
# for up to date while it is missing (a deleted peaks.h5, or a whole capture folder, is
# made again with what depends on it) or delete after the run.
XFILES  := crosscheck.h5 crosscheck_trusted.ply crosscheck_classes.ply crosscheck_classes.png
EVFILES := table.txt metrics.json metrics.csv evaluation.h5
CHAIN   := $(foreach n,$(ALL_NTU),$(foreach f,peaks.h5 points.h5 $(XFILES),\
             $(OUT)/res/ntu$(n)/$(f)) $(foreach f,capture.yaml cam1.tif cam2.tif truth.h5,\
             $(SIM)/scan_ntu$(n)/$(f))) $(foreach f,$(EVFILES),$(OUT)/eval/$(f))

.PHONY: all

all: $(OUT)/eval/table.txt $(CHAIN)
	@echo
	@echo "demo: everything is in $(OUT)/ (eval/table.txt, eval/figures/, res/ntu*/*.ply)"

# ---- simulate: calibration poses once, each scan on its own (parallel under -j)
$(SIM)/calibration/done: $(RIG) $(SCENE)
	$(T3D) -q simulate $(RIG) $(SCENE) -o $(SIM) --poses $(POSES) --no-scans -j $(SIMJOBS)
	touch $@

# (one recipe makes all four files of a capture)
$(SIM)/scan_ntu%/capture.yaml $(SIM)/scan_ntu%/cam1.tif $(SIM)/scan_ntu%/cam2.tif \
$(SIM)/scan_ntu%/truth.h5: $(RIG) $(SCENE)
	$(T3D) -q simulate $(RIG) $(SCENE) -o $(OUT)/parts/ntu$* --poses 0 --ntu $* -j $(SIMJOBS)
	rm -rf $(SIM)/scan_ntu$* && mkdir -p $(SIM) && mv $(OUT)/parts/ntu$*/scan_ntu$* $(SIM)/
	rm -rf $(OUT)/parts/ntu$*

# ---- calibrate from the board poses (the pipeline runs on the estimated calibration)
$(CAL): $(SIM)/calibration/done $(RIG)
	$(T3D) -q calibrate $(SIM)/calibration --rig $(RIG) -o $(OUT)/cal

# ---- per capture: scan -> triangulate -> crosscheck
$(OUT)/res/ntu%/peaks.h5: $(SIM)/scan_ntu%/capture.yaml $(SIM)/scan_ntu%/cam1.tif \
                          $(SIM)/scan_ntu%/cam2.tif $(RIG) $(CAL)
	$(T3D) -q scan $(RIG) $(SIM)/scan_ntu$* -o $@ --calibration $(CAL)

$(OUT)/res/ntu%/points.h5: $(OUT)/res/ntu%/peaks.h5 $(CAL)
	$(T3D) -q triangulate $(RIG) $< $(CAL) -o $@

# (one recipe makes the four files of a cross-check)
$(foreach f,$(XFILES),$(OUT)/res/ntu%/$(f)): $(OUT)/res/ntu%/points.h5 $(CAL)
	$(T3D) -q crosscheck $(RIG) $< $(CAL) -o $(OUT)/res/ntu$*/crosscheck.h5 --fuse

# ---- evaluate against the simulator's truth and the clear-water reference
# (a pattern rule, % = eval: one recipe makes all its files, in any version of make)
# It follows every file of the cross-checks (made together: a missing cloud is made
# again with its crosscheck.h5, which evaluate reads).
$(foreach f,$(EVFILES),$(OUT)/%/$(f)): $(foreach n,$(ALL_NTU),$(foreach f,$(XFILES),\
                                        $(OUT)/res/ntu$(n)/$(f))) $(TRUTHS)
	$(T3D) -q evaluate $(RIG) $(XCHECKS) --reference $(OUT)/res/ntu$(REF_NTU)/crosscheck.h5 \
		-o $(OUT)/eval
