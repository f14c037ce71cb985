"""The models' array interface, which the direct backend and the FMU slave both drive, against the named one."""
import numpy as np
import pytest

from ginscal.components import MODELS

COSIM = [m for m in MODELS.values() if m.kind == "cosim"]


def perturbed_inputs(model_class, k: int) -> np.ndarray:
    """The start values of the inputs, the GINS ones moved by a small amount that changes with k."""
    values = np.array([float(v.start) for v in model_class.of_causality("input")])
    for i, name in enumerate(model_class.input_names()):
        if name.startswith("gins_"):
            values[i] += (1e-7 if "itude" in name else 1e-2) * np.sin(k + i)
    return values


@pytest.mark.parametrize("model_class", COSIM, ids=lambda m: m.name)
def test_the_array_interface_gives_the_values_of_the_named_one(model_class):
    """set_input_array ≡ set_inputs by name, output_array ≡ outputs() in output_names order, over 20 steps."""
    by_array, by_name = model_class(), model_class()
    names = model_class.output_names()
    assert len(names) == len(by_array.output_array()) > 0
    for k in range(20):
        u = perturbed_inputs(model_class, k)
        by_array.set_input_array(u)
        by_name.set_inputs(dict(zip(model_class.input_names(), u.tolist())))
        by_array.do_step(float(k), 1.0)
        by_name.do_step(float(k), 1.0)
        assert by_array.output_array().tolist() == list(by_name.outputs().values())
        assert list(by_name.outputs()) == list(names)
    assert np.any(by_array.output_array() != model_class().output_array())  # the steps changed something

