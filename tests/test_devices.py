"""The CPU device count effcompare asks JAX for, and how size's worker count follows it."""

import jax
import pytest

import effcompare
from effcompare import workers


def test_device_count_from_the_environment(monkeypatch):
    monkeypatch.setenv("EFFCOMPARE_DEVICES", "3")
    assert effcompare._cpu_devices() == 3
    monkeypatch.setenv("EFFCOMPARE_DEVICES", "0")
    assert effcompare._cpu_devices() == 1  # at least one
    monkeypatch.setenv("EFFCOMPARE_DEVICES", "many")
    with pytest.warns(UserWarning, match="EFFCOMPARE_DEVICES='many'"):
        assert effcompare._cpu_devices() == workers.available_cores()
    monkeypatch.delenv("EFFCOMPARE_DEVICES")
    assert effcompare._cpu_devices() == workers.available_cores()


def test_the_count_is_fixed_once_jax_has_started():
    jax.devices()  # the backend is up
    assert effcompare.set_cpu_devices(len(jax.devices()) + 1) is False
    assert len(jax.devices()) >= 1


def test_size_auto_workers_leave_the_devices_their_cores():
    auto = "auto"
    cores, devices = workers.available_cores(), len(jax.devices())
    assert workers.workers(auto, 100) == cores  # compare: one process per core
    assert workers.workers(auto, 100, split_batches=True) == max(1, cores // devices)
    assert workers.workers("2", 100, split_batches=True) == 2  # asked for: kept
    assert workers.workers(auto, 1, split_batches=True) == 1
