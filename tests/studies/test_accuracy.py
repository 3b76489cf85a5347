"""Tests of gaitlab.studies.accuracy: the sec. 6.3 model-accuracy experiment."""

from gaitlab.studies.accuracy import accuracy_experiment


def test_accuracy_experiment_structure_and_ordering():
    res = accuracy_experiment(links=[3], noise_levels=[1.0], trials=1, cycles=15, seed=4)
    entry = res["links"]["3"]
    assert entry["noise"] == [1.0]
    rms = entry["rms"]
    assert set(rms) == {"data_driven", "analytic", "template"}
    assert rms["data_driven"][0] < 0.5 * rms["template"][0]
    assert rms["analytic"][0] < 0.5 * rms["template"][0]
