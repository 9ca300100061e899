"""BatchConfig rejects options that contradict each other (no Ray started)."""

from __future__ import annotations

import pytest

from h2h.batch.engine import BatchConfig
from h2h.errors import ConfigError


def test_more_detection_processes_than_recover_cpus_is_a_config_error_when_bound():
    # a bound recover task's detection processes share its CPUs: two on one CPU give no parallelism
    with pytest.raises(ConfigError, match="--stage-cpus recover=2"):
        BatchConfig(detect_workers=2)
    assert BatchConfig(detect_workers=2, stage_cpus={"recover": 2.0}).cpus("recover") == 2.0
    assert not BatchConfig(detect_workers=2, bind_cpus=False).bind_cpus
    # a batch without recover (importer sources) has no detection to share CPUs
    BatchConfig(detect_workers=2, stages=("retarget", "export"))
