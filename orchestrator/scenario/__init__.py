"""What is to be simulated: scenario files, the models' interfaces, units and seeded draws.

Owns:

- :mod:`.yaml_data` — a YAML file read as plain data (no tags, no duplicate keys);
- :mod:`.schema` — the file's structure (pydantic); :mod:`.resolve` — its meaning;
  :mod:`.load` — :func:`load_scenario`, :func:`scenario_from_dict`;
- :mod:`.spec` — the resolved :class:`Scenario` (every value in SI);
- :mod:`.quantities` — unit-bearing values (``"-1500 ft/s"``), decimal-exact;
- :mod:`.draws` — seeded random parameters of run k (normal, uniform, fixed);
- :mod:`.injections` — the ``injections:`` schedule onto v0 and the FMI slots;
- :mod:`.overrides` — :func:`~.overrides.apply_overrides`, ``--set PATH=VALUE``;
- :mod:`.sweep` — a ``sweep:`` section as the list of its points' scenarios;
- :mod:`.interfaces` — a model's variables from its declarations or its
  ``modelDescription.xml``; :mod:`.builtin_fmus` — the built FMUs of the built-in models.

May import: ``ginscal.components`` model declarations (``MODELS``,
``variables``, ``units``) and ``ginscal.fmus.build`` (where the FMUs are);
no other orchestrator subpackage. Everything else builds on it.

Scenario format (see ``scenarios/paper_true_model.yaml``)::

    name: paper_true_model            # [A-Za-z0-9_-]+
    description: ...                  # optional
    time: {start: 0 s, stop: 5000 s, step: 1 s}
    parameters: {latitude0: 36.4 deg} # set on every instance declaring that parameter
    instances:                        # name -> {model: X} or {fmu: path.fmu}, + parameters
      truth: {model: TrueModel}
    connections:                      # "a.out -> b.in", or a group
      - from: gins                    #   one source, one or several targets,
        to: [case1, case2]            #   output -> input variable map
        variables: {latitude: gins_latitude}
    random: {seed: 1, normal: {gins.gyro_bias_x: 0.01 deg/h}, seeds: [gins.seed]}
                                      # a 1-sigma may name a parameter: case3.prior_gyro_bias_x,
                                      # or all at once: {gins.*: case3.prior_*}
    monte_carlo: {runs: 100, record_every: 10 s}   # optional: defaults of `ginscal mc`

Optional besides (:mod:`.injections`, :mod:`.draws`, :mod:`.sweep`, :mod:`.overrides`)::

    parameters: {injections: [{time: 0 s, v_east: -1500 ft/s}, {time: 2500 s, v_north: -1500 ft/s}]}
    random: {normal: {gins.x: {mean: 1 deg/h, sigma: 0.1 deg/h}}, uniform: {gins.y: [0 m, 1 m]},
             fixed: {gins.z: 2 ug}}
    sweep: {product: {parameters.v0_east: [-250 ft/s, -1000 ft/s]}, zip: {time.stop: [...]}}

and :func:`.overrides.apply_overrides` (``--set PATH=VALUE``) changes any
value of the parsed file by its path before it is resolved.

Every problem is a :class:`ScenarioError` of one line,
``FILE: FIELD.PATH: what is wrong`` (``FILE: line L, column C: ...`` for
YAML syntax).
"""
from .load import load_scenario, scenario_from_dict
from .spec import Scenario, ScenarioError

__all__ = ["Scenario", "ScenarioError", "load_scenario", "scenario_from_dict"]
