# make test-long: the hypothesis properties of the fixed-point IK (issue 14) and of the
# rest of the suite under the "long" profile of tests/conftest.py (random, ten times the
# examples): the hunt `make test` has no time for. Minutes, not seconds.
.PHONY: test-long
test-long: $(STAMP)
	HYPOTHESIS_PROFILE=long $(PY) -m pytest -q tests/test_fw_ik_props.py tests/test_fw_kinematics.py tests/test_fw_math.py
# The chain update with a power cut at every page of one node's update (tests/test_boot_chain.py;
# make test runs two of the cut points).
test-long: test-long-boot
.PHONY: test-long-boot
test-long-boot: $(STAMP) firmware
	ROBOMAT_BOOT_CUTS=all $(PY) -m pytest -q -n $(PYTEST_WORKERS) tests/test_boot_chain.py
