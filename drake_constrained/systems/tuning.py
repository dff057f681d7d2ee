"""Live tuning: a controller's gains from MeshCat sliders, through input ports.

:class:`SliderSource` is a ``LeafSystem`` whose one output (size 1) is the value
of a MeshCat slider; :func:`add_gain_sliders` returns an *extra* of
:func:`~drake_constrained.simulation.build_diagram` that adds one slider per
tunable gain of the controller (``alpha`` of the SQP and the QP, ``K_k`` and
``K_r`` of the kinematic law: :attr:`ControllerSystem.gain_names`) and connects
its source to the controller's gain input. The controller reads the port at each
of its periodic updates, so a slider moved between t_n-1 and t_n sets the gain of
the step computed at t_n. Without the extra the ports stay unconnected and the
gains are the scenario's.
"""

from __future__ import annotations

from pydrake.geometry import Meshcat
from pydrake.systems.framework import LeafSystem

#: Gain -> (lower, upper, step) of its slider; ``None`` bounds are set from the
#: scenario's value (0 .. max(10 x value, 100), 1000 steps).
SLIDER_RANGES = {"alpha": (0.0, 1.0, 0.01), "K_k": None, "K_r": None}


class SliderSource(LeafSystem):
    """Output ``value`` (1): the MeshCat slider ``name``'s value now.

    The slider is added to ``meshcat`` (range [lower, upper], ``step``, starting
    at ``value``) when the system is made. The output is computed from the slider
    whenever it is evaluated at a new time (the value is outside the Context: a
    source of the user's input, like a joystick's).
    """

    def __init__(
        self, meshcat: Meshcat, name: str, value: float, lower: float, upper: float, step: float
    ):
        super().__init__()
        self.set_name(f"slider_{name}")
        self._meshcat = meshcat
        self.slider = name
        meshcat.AddSlider(name, lower, upper, step, value)
        self.value_output = self.DeclareVectorOutputPort("value", 1, self._calc)

    def _calc(self, context, output):
        output.SetAtIndex(0, self._meshcat.GetSliderValue(self.slider))


def slider_range(name: str, value: float) -> tuple[float, float, float]:
    """(lower, upper, step) of gain ``name``'s slider around its scenario ``value``."""
    fixed = SLIDER_RANGES.get(name)
    if fixed is not None:
        return fixed
    upper = max(10.0 * value, 100.0)
    return 0.0, upper, upper / 1000.0


class GainSliders:
    """The extra (see the module docstring); ``sources`` maps gain -> SliderSource."""

    def __init__(self, meshcat: Meshcat):
        self.meshcat = meshcat
        self.sources: dict[str, SliderSource] = {}

    def __call__(self, wiring) -> None:
        controller = wiring.controller
        names = getattr(controller, "gain_names", ())
        for name in names:
            self.meshcat.DeleteSlider(name, strict=False)
            value = float(getattr(controller, name))
            lower, upper, step = slider_range(name, value)
            source = wiring.builder.AddSystem(
                SliderSource(self.meshcat, name, value, lower, upper, step)
            )
            wiring.builder.Connect(source.value_output, controller.GetInputPort(name))
            self.sources[name] = source


def add_gain_sliders(meshcat: Meshcat) -> GainSliders:
    """An extra that tunes the controller's gains from sliders in ``meshcat``."""
    return GainSliders(meshcat)
