# make test-long: the hypothesis properties of the fixed-point IK (issue 14) and of the
# rest of the suite under the "long" profile of tests/conftest.py (random, ten times the
# examples): the hunt `make test` has no time for. Minutes, not seconds.
.PHONY: test-long
test-long: $(STAMP)
	HYPOTHESIS_PROFILE=long $(PY) -m pytest -q tests/test_fw_ik_props.py tests/test_fw_kinematics.py tests/test_fw_math.py
