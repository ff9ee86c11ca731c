"""Exercise graders of lesson 08 (velocity obstacles): ``08.1``."""

from __future__ import annotations

from . import _compare, _exercise, _number, _require_vehicle


@_exercise("08.1", "Time to collision [s] of the head-on encounter of lesson 08.", ("p",))
def _grade_08_1(answer, p):
    from ..obstacles import Obstacle, time_to_collision

    p = _require_vehicle(p)
    ob = Obstacle("head-on", (20.0, 0.0), velocity=(-0.5, 0.0), radius=1.0)
    t_c = time_to_collision((0.0, 0.0), (1.5, 0.0), p.r_A, [ob])[0]
    R = p.r_A + ob.radius
    _compare(
        "08.1",
        _number("08.1", answer),
        t_c,
        rtol=1e-6,
        hint="contact is when the centres are R = r_A + r_o apart; they close at the relative "
        "speed |v_A - v_B|.",
        mistakes=[
            (20.0 / 2.0, "that is when the centres meet; contact happens R = r_A + r_o earlier."),
            ((20.0 - ob.radius) / 2.0, "the ego vehicle has a radius too: R = r_A + r_o."),
            ((20.0 - R) / 1.5, "the obstacle moves toward you: use the relative speed 2 m/s."),
            ((20.0 - R) / 1.0, "head-on, the speeds add: the relative speed is 1.5 + 0.5 m/s."),
        ],
    )
