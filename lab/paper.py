"""The papers qlab reproduces, and their parameters: the one place defaults come from.

Cite a paper in user-facing text by its :attr:`Paper.tag` (e.g. ``[Hara]``) or its full
:attr:`Paper.citation`; never by a file name. Every number a paper gives (learning rates,
discounts, step counts, trial counts, bins) is defined here with the section it comes from. The
tasks and the report read them from here; a crawling robot's learning defaults are part of its
description (``[learning]`` in its ``robot.toml``), which cites the paper and which a test holds
equal to :data:`HARA_LEARNING`.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

__all__ = ["Paper", "PAPERS", "HARA", "PARK", "LAMP", "cite", "HARA_LEARNING"]


@dataclass(frozen=True)
class Paper:
    """One source paper.

    Attributes:
        key: short identifier used in code ("hara", "park", "lamp").
        tag: short citation for running text, e.g. "[Park 2004]".
        citation: the full reference, as far as the paper's text gives it.
        topic: what qlab takes from it.
    """

    key: str
    tag: str
    citation: str
    topic: str


PARK = Paper(
    key="park",
    tag="[Park 2004]",
    citation=(
        'Kui-Hong Park, Jun Jo and Jong-Hwan Kim, "Stabilization of Biped Robot based on Two mode '
        'Q-learning", 2nd International Conference on Autonomous Robots and Agents (ICARA), '
        "Palmerston North, New Zealand, December 2004."
    ),
    topic="two-mode Q-learning with failure Q values; the grid world; the HSR-IV biped's balance",
)
HARA = Paper(
    key="hara",
    tag="[Hara]",
    citation=(
        "Hara et al., book chapter on Q-learning of a caterpillar-shaped and a starfish-shaped robot "
        'with an off-line reward-database simulator (sections "Analysis of robotic advancement '
        'motions generated in Q-learning" and "Acquisition of robotic planar motion by '
        'Q-learning"); the text gives no title line.'
    ),
    topic="the reward-database method; caterpillar and starfish robots; motion forms; slopes; weighting rule",
)
LAMP = Paper(
    key="lamp",
    tag="[Lamp robot]",
    citation=(
        '"Multi Behavior Learning of Lamp Robot based on Q-learning", Korean journal paper with an '
        "English abstract; the authors are not given in the text."
    ),
    topic="behaviours learned by Q-learning and coordinated by subsumption; the convergence criterion; "
    "the learning-rate sweep",
)

PAPERS = MappingProxyType({p.key: p for p in (HARA, PARK, LAMP)})


def cite(key: str) -> str:
    """The short tag of paper ``key`` ("hara", "park" or "lamp")."""
    return PAPERS[key].tag


# Off-line Q-learning on reward databases as [Hara] reports it: 4.1 (caterpillar: 25 actions,
# random action policy, alpha 0.9, gamma 0.8, 3 runs, 10000 steps, converged around 5000 steps)
# and 5.1 (starfish: 81 actions, alpha 0.9, gamma 0.9; no step count). The paper's words, for
# the record and the report: a robot learns with the [learning] section of its own description
# (qlab.robots.LearningDefaults), which cites these and a test holds equal to them.
HARA_LEARNING = MappingProxyType(
    {
        "caterpillar": MappingProxyType({"alpha": 0.9, "gamma": 0.8, "runs": 3, "steps": 10000}),
        "starfish": MappingProxyType({"alpha": 0.9, "gamma": 0.9}),
    }
)


# The convergence criterion of [Lamp robot] 3.1: the perturbation of the accumulated Q table
# between evaluation points stays under a threshold this many times in a row.
CONVERGENCE_WINDOW = 20

# Reported paper values used by the reproduce report (the paper's words, not ours).
HARA_RESULTS = MappingProxyType(
    {
        "caterpillar_mm_per_step": 4.3,  # [Hara] 4.1
        "caterpillar_converged_steps": 5000,  # [Hara] 4.1
        "starfish_mm_per_step": 9.0,  # [Hara] 5.1
        "starfish_over_caterpillar": 2.1,  # [Hara] 5.1: "twice"; 9.0 / 4.3
        "type_d_form": (2, 14, 20),  # [Hara] 4.2, posture ids as the paper numbers them
    }
)


# The HSR-IV biped's balance experiment, [Park 2004] section 3 (3.1 robot, 3.2 implementation,
# Fig. 6 state bins, 3.3 results and Table 1). Angles in degrees, ZMP in mm, times in seconds.
# Fig. 6 is garbled in the text; the edges below are the reading qlab adopts (see the biped docs).
PARK_BIPED = MappingProxyType(
    {
        "servos": 12,  # 3.1: 12 RC servo motors, no upper body
        "pads_per_sole": 4,  # 3.1: eight FSRs in the soles; eq. (6) sums four corner forces
        "control_period_s": 0.020,  # 3.1: the slave micro-controller drives the servos every 20 ms
        "trial_ticks": 200,  # 3.2: a trial lasts four seconds = 200 control ticks
        "reset_s": 4.0,  # 3.2: four seconds between trials to move back to the initial posture
        "ankle_roll_edges_deg": (-10.0, -6.0, -3.0, -1.0, 1.0, 3.0, 6.0, 10.0),  # Fig. 6, 9 bins
        "ankle_velocity_values_deg": (-0.5, 0.0, 0.5),  # Fig. 6, 3 bins (per 20 ms)
        "zmp_y_edges_mm": (-70.0, -45.0, -25.0, -12.0, -4.0, 4.0, 12.0, 25.0, 45.0, 70.0),  # Fig. 6, 11 bins
        "n_states": 297,  # 3.2: 9 x 3 x 11
        "actions_deg_per_tick": (0.5, 0.0, -0.5),  # 3.2: ankle roll velocity during 20 ms
        "reward_resist": 100.0,  # 3.2: an action opposite to the external force
        "reward_failure": -100.0,  # 3.2: the angle or ZMP constraint exceeded
        "reward_instant_numerator": 50.0,  # 3.2: r = 50 / (10 + |ZMP_y|)
        "reward_instant_offset_mm": 10.0,
        "learning_trials": 800,  # 3.2 / 3.3
        "test_trials": 80,  # 3.3
        "alpha": 0.1,  # 3.2
        "gamma": 0.9,  # 3.2
        "p_min": 0.1,  # 3.2: pNmin
        "eta": 0.9,  # 3.2
        "c": 4,  # 3.2: step length l(c) = c
        "p_cap": 0.99,  # 2.2: 1 - epsilon (the biped section gives none; the grid world's value)
        "robot_hours": 1.5,  # 3.3: "one and half hours to complete 800 trials"
    }
)
# The two-mode learner's parameters on [Park 2004]'s grid world, section 2.2: step length l(c) = c
# with c = 2, pNmin = 0.1, eta = 0.9 and the cap 1 - epsilon = 0.99 (the biped's are PARK_BIPED's).
PARK_GRID = MappingProxyType({"c": 2, "p_min": 0.1, "eta": 0.9, "p_cap": 0.99})

# Table 1 of [Park 2004]: successes and trials longer than 100 ticks in 80 test trials.
PARK_BIPED_RESULTS = MappingProxyType(
    {
        "q": MappingProxyType({"successes": 19, "longer_than_100": 30}),
        "two-mode": MappingProxyType({"successes": 33, "longer_than_100": 49}),
    }
)

# The lamp robot of [Lamp robot]: what the paper fixes (section in the comment). The tick, the
# scenarios, the threshold and the geometry are qlab's and live with the lamp task, not here.
LAMP_PARAMS = MappingProxyType(
    {
        "servo_range_deg": (0.0, 180.0),  # 2-2: shoulder and head servos limited to 180 deg
        "angle_bins": 10,  # 2-2, Table 1: each servo angle in 10 equal parts (180/10 deg)
        "distance_range_cm": (3.0, 300.0),  # 2-2 and Table 3: SRF04 range 3 cm - 3 m
        "distance_bins": 10,  # 2-2, Table 1: the distance in 10 equal parts (300/10 cm)
        "n_states": 1000,  # Table 1: 10 x 10 x 10
        "actions": ("servo up", "servo down", "light on", "light off"),  # 2-2
        "servo_torque_kgcm": 10.0,  # Table 3: RBM-606MG, about 10 kg cm
        "person_trigger_cm": 200.0,  # 2-1: reacts to a person from 2 m ...
        "person_stop_cm": 50.0,  # 2-1: ... who approaches to about 50 cm
        "object_trigger_cm": 30.0,  # 2-1: an object near 30 cm or less lights the desk
        "behaviours": ("ready", "person", "light", "stop"),  # 2-1, Fig. 2: lowest to highest priority
        "alpha": 0.5,  # 3-1 and Figs. 4-5: learning rate
        "gamma": 0.5,  # 3-1: discount rate
        "epsilon": 0.1,  # 3-1: random action ratio
        "reward_every": 10,  # 3-1: the reward is followed every 10 scenarios (Fig. 8)
        "figure_scenarios": 300,  # 4, Figs. 7-9: the curves shown at the stage of 300 scenarios
        "reward_late": 2.0,  # 4, Fig. 8: the reward reaches about 2.0 in the latter half
        "learning_rates": (0.25, 0.5, 0.75, 1.0),  # 4, Fig. 10
        "fastest_learning_rate": 0.5,  # 4, Fig. 10: converges most rapidly
    }
)
