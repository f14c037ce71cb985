"""The lean FMU slave's own value store, driven in-process as pythonfmu's C++ layer drives it."""
import pytest

from ginscal.components.platform_models import GinsPlatformModel
from ginscal.components.units import FOOT
from ginscal.fmus.slave import ModelSlave, contiguous


class GinsPlatform(ModelSlave):
    model_class = GinsPlatformModel


@pytest.fixture
def slave():
    return GinsPlatform(instance_name="test", resources=None)


def refs_of(slave):
    return {v.name: v.value_reference for v in slave.vars.values()}


def test_values_by_value_reference_and_type_checks(slave):
    refs = refs_of(slave)
    outputs = [refs[n] for n in GinsPlatformModel.output_names()]
    assert slave.get_real(outputs) == GinsPlatformModel().output_array().tolist()
    assert slave.get_integer([refs["seed"]]) == [0]
    with pytest.raises(TypeError, match="not Real"):
        slave.get_real([refs["latitude0"], refs["seed"]])
    with pytest.raises(TypeError, match="not Integer"):
        slave.set_integer([refs["v0_east"]], [3])
    with pytest.raises(TypeError, match="not Real"):
        slave.set_real([refs["seed"]], [3.0])


def test_parameters_set_by_value_reference_build_the_model_and_steps_match_it(slave):
    refs = refs_of(slave)
    slave.set_real([refs["v0_north"], refs["gyro_bias_x"]], [40 * FOOT, 1e-7])
    slave.set_integer([refs["seed"]], [11])
    slave.exit_initialization_mode()
    model = GinsPlatformModel({"v0_north": 40 * FOOT, "gyro_bias_x": 1e-7, "seed": 11})
    outputs = [refs[n] for n in GinsPlatformModel.output_names()]
    for k in range(3):
        slave.do_step(float(k), 1.0)
        model.do_step(float(k), 1.0)
    assert slave.get_real(outputs) == model.output_array().tolist()
    assert slave._get_fmu_state()["variables"]["seed"] == 11


def test_contiguous_value_references():
    assert contiguous((4, 5, 6)) == slice(4, 7)
    assert contiguous((4, 6)) is None and contiguous((5, 4)) is None and contiguous(()) is None
