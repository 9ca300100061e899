"""BatchConfig rejects options that contradict each other (no Ray started)."""

from __future__ import annotations

import pytest

from h2h.batch.engine import BatchConfig
from h2h.errors import ConfigError


def test_more_detection_processes_than_recover_cpus_is_a_config_error_when_bound():
    # a bound recover task's detection processes share its CPUs: two on one CPU give no parallelism
    with pytest.raises(ConfigError, match="--stage-cpus recover=2"):
        BatchConfig(detect_workers=2)  # workers None: every CPU of the machine, bound
    assert BatchConfig(detect_workers=2, stage_cpus={"recover": 2.0}).cpus("recover") == 2.0
    assert not BatchConfig(detect_workers=2, bind_cpus=False).bind_cpus
    # a batch without recover (importer sources) has no detection to share CPUs
    BatchConfig(detect_workers=2, stages=("retarget", "export"))


def test_tasks_are_bound_only_where_they_can_fill_the_machine():
    # an embedded cluster of fewer CPUs than the machine leaves its tasks' extra threads the CPUs
    # nobody asked for (1 worker on 2 cores: 0.70 frames/s bound, 0.78 unbound)
    assert not BatchConfig(workers=1).binds(machine_cpus=2)
    assert BatchConfig(workers=2).binds(machine_cpus=2)
    assert BatchConfig().binds(machine_cpus=64)  # workers None: all of the machine's CPUs
    assert BatchConfig(workers=1, address="10.0.0.5:6379").binds(machine_cpus=2)  # the cluster's CPUs
    assert not BatchConfig(workers=2, bind_cpus=False).binds(machine_cpus=2)
