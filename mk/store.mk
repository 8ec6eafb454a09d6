# mk/store.mk - the persisted calibration's long checks (issue 15 part B), part of
# `make test-long`: a power cut at every flash operation of a store, one run per cut point,
# on the host engine's chain and on the image engine (tests/test_calib_persist.py and
# tests/test_store_image.py sweep a representative subset in `make test`).
.PHONY: test-long-store
test-long: test-long-store
test-long-store: $(STAMP)
	ROBOMAT_FULL_SWEEP=1 $(PY) -m pytest -q -n 0 tests/test_calib_persist.py tests/test_store_image.py -k power_cut
