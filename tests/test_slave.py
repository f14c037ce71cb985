"""The lean FMU slave's own value store, driven in-process as pythonfmu's C++ layer drives it."""
import pytest

from ginscal.components.models.calibration_filter import CalibrationFilterModel
from ginscal.components.models.platform import GinsPlatformModel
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


class CalibrationFilter(ModelSlave):
    model_class = CalibrationFilterModel


def test_the_per_step_writes_of_every_input_and_reads_of_every_output_equal_the_model_driven_alone():
    """A filter slave given all its inputs in order each step (one slice write) and read in order (one
    slice) against the model itself, and against reads and writes of the same values in another order."""
    slave = CalibrationFilter(instance_name="test", resources=None)
    refs = refs_of(slave)
    inputs = [refs[n] for n in CalibrationFilterModel.input_names()]
    outputs = [refs[n] for n in CalibrationFilterModel.output_names()]
    slave.exit_initialization_mode()
    model = CalibrationFilterModel()
    starts = [float(v.start) for v in CalibrationFilterModel.of_causality("input")]
    for k in range(4):
        u = [s + (1e-8 * (k + 1) if n.startswith("gins_") else 0.0)
             for s, n in zip(starts, CalibrationFilterModel.input_names())]
        if k % 2:
            slave.set_real(inputs[::-1], u[::-1])
        else:
            slave.set_real(inputs, u)
        slave.do_step(float(k), 1.0)
        model.set_input_array(u)
        model.do_step(float(k), 1.0)
        assert slave.get_real(outputs) == model.output_array().tolist()
        assert slave.get_real(outputs[::-1]) == model.output_array().tolist()[::-1]
    assert slave.get_real(inputs) == u
    assert model.output_array()[CalibrationFilterModel.output_names().index("est_gyro_bias_x")] != 0.0


def test_pythonfmu_is_the_minor_the_loader_and_the_slave_are_written_for():
    """fmus/loader/ginscal_loader.c and fmus/slave.py rely on pythonfmu 0.7's internals (pyproject.toml pins it)."""
    import pythonfmu

    assert pythonfmu.__version__.split(".")[:2] == ["0", "7"], (
        f"pythonfmu {pythonfmu.__version__} is installed, but the loader and the slave are written for 0.7: check "
        f"the internals they use (ginscal_loader.c: the slave instance layout; slave.py: Fmi2Slave's variable "
        f"dispatch) before moving the pin in pyproject.toml")


def test_the_fast_io_arrays_cannot_be_rebound(slave):
    """The loader keeps the addresses of the input and output arrays: rebinding them raises, writing into them
    is what a step does."""
    import numpy as np

    for name in ("_inputs", "_outputs"):
        array = getattr(slave, name)
        with pytest.raises(AttributeError, match="fast-I/O array"):
            setattr(slave, name, np.zeros_like(array))
        assert getattr(slave, name) is array
        array[:] = array  # writing into it is allowed
