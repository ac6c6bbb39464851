"""Calibration: fit a robot's free physical parameters to measured targets, and keep the record.

The servo and carpet models (``robot.toml [servo]``, ``terrains.toml [surfaces.carpet]``) have
parameters no data sheet gives: the servo's dead band, stiffness (proportional band) and damping,
the carpet pile's tangential stiffness and damping, its friction. :func:`calibrate` fits the ones
a targets file declares free (each with a range) to measured targets, and writes a calibration
record (targets, fitted values, residuals, the search history) that the robot's ``robot.toml``
cites, so every database built from the robot cites it too (the record is part of the robot's
fingerprint).

Targets (TOML) are quantities measured on the real robot, e.g. from [Hara] 4.1-4.2::

    robot = "caterpillar"
    terrain = "flat"
    [[free]]
    name = "carpet.pile_stiffness"   # N/m
    low = 50.0
    high = 800.0
    [[target]]
    kind = "cycle_speed"              # the cycle's mean travel per step (mm/step)
    cycle = [2, 14, 20]
    value = 4.3
    [[target]]
    kind = "cycle_is_best"            # no cycle of the table beats it (relative gap, 0 = best)
    cycle = [2, 14, 20]

or a CSV of transitions measured on a rig (columns ``from,to,dx,dy,dyaw``; mm, mm, deg), which
are re-executed, each from a settled start, and compared one by one.

The search is a Latin-hypercube design over the free ranges followed by a bounded Nelder-Mead
from the best design point (scipy), each evaluation one tour of the transitions that matter (the
whole table when a target asks which cycle is best) with one repeat.

The wing sits above ``qlab.sim`` and ``qlab.measure`` (it runs the robots and their builds);
nothing below it imports it (a test holds the import contract). Its parts: :mod:`.targets`
(targets files and their checks), :mod:`.model` (the model with parameters set, its tables),
:mod:`.fit` (the search and the sensitivity table), :mod:`.records` (the record files) and
:mod:`.held_out` (what was not fitted).

Example:
    >>> rec = load_record("caterpillar")  # doctest: +SKIP
    >>> rec["fitted"], rec["residuals"]  # doctest: +SKIP
"""

from qlab.calibration.fit import calibrate, evaluate, sensitivity, sensitivity_study
from qlab.calibration.held_out import held_out_claims, optimum_stability
from qlab.calibration.model import (
    PARAMETERS,
    best_cycle,
    current_values,
    cycle_speed,
    cycle_walk,
    measure_table,
    with_parameters,
)
from qlab.calibration.records import (
    HELD_OUT_BEFORE_FILE,
    HELD_OUT_FILE,
    RECORD_FILE,
    RECORD_FORMAT,
    RECORD_VERSION,
    SENSITIVITY_FILE,
    load_record,
    record_path,
    write_record,
)
from qlab.calibration.targets import (
    PILE_PARAMETERS,
    TARGET_KINDS,
    FreeParameter,
    Target,
    Targets,
    check_contact,
    check_ranges,
    check_targets,
    read_targets,
)

__all__ = [
    "PARAMETERS",
    "PILE_PARAMETERS",
    "TARGET_KINDS",
    "FreeParameter",
    "Target",
    "Targets",
    "read_targets",
    "check_targets",
    "check_ranges",
    "check_contact",
    "with_parameters",
    "current_values",
    "measure_table",
    "cycle_speed",
    "best_cycle",
    "cycle_walk",
    "evaluate",
    "calibrate",
    "sensitivity",
    "sensitivity_study",
    "RECORD_FILE",
    "RECORD_FORMAT",
    "RECORD_VERSION",
    "SENSITIVITY_FILE",
    "HELD_OUT_FILE",
    "HELD_OUT_BEFORE_FILE",
    "record_path",
    "write_record",
    "load_record",
    "optimum_stability",
    "held_out_claims",
]
