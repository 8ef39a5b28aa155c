# The demo pipeline, driven by files: a rerun redoes only what changed, and
# `make -j2 demo` runs independent captures in parallel.
# Called from the Makefile with T3D (the turbid3d executable), OUT, RIG and SCENE.
NTUS  ?= 0.3 1.4 3.3 6 8
SCANS := $(foreach n,$(NTUS),$(OUT)/scan_ntu$(n)/capture.yaml)

.PHONY: all
all: $(OUT)/calibration_true.yaml $(SCANS)
	@echo
	@echo "demo: simulated captures in $(OUT)/"
	@for n in $(NTUS); do ls -1 $(OUT)/scan_ntu$$n; done | sort | uniq -c | sed 's/^/  /'

$(OUT)/calibration_true.yaml: $(RIG) $(SCENE)
	$(T3D) -q simulate $(RIG) $(SCENE) -o $(OUT) --poses 0 --no-scans

$(OUT)/scan_ntu%/capture.yaml: $(RIG) $(SCENE)
	$(T3D) -q simulate $(RIG) $(SCENE) -o $(OUT).parts/ntu$* --poses 0 --ntu $*
	rm -rf $(OUT)/scan_ntu$* && mkdir -p $(OUT) && mv $(OUT).parts/ntu$*/scan_ntu$* $(OUT)/
	rm -rf $(OUT).parts/ntu$*
