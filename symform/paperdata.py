"""The numbers the paper reports, quoted (paper: simulation tables and the text after them).

Only for comparison in reports: nothing in symform is computed from these values.
The paper does not say whether its tracking and consistency errors are maxima, RMS values
or final values, nor over which window; reports compare against our max and RMS over the
steady-state window and say so.
"""
from __future__ import annotations

#: Table 1: "Drone 2/4: Roll/Pitch/Yaw Error" (rad).
TRACKING_ERROR = {
    "SIDO": {2: (2.5e-5, 2.3e-5, 2.7e-5), 4: (2.6e-5, 2.4e-5, 2.8e-5)},
    "IDO": {2: (3.1e-5, 3.0e-5, 3.2e-5), 4: (3.2e-5, 3.1e-5, 3.3e-5)},
    "COM": {2: (1.2e-2, 1.1e-2, 1.3e-2), 4: (1.3e-2, 1.2e-2, 1.4e-2)},
}

#: Table 2: "Drone 2/4: Consistency Error" (rad).
CONSISTENCY_ERROR = {
    "SIDO": {2: 1.8e-6, 4: 1.9e-6},
    "IDO": {2: 2.0e-6, 4: 2.1e-6},
    "COM": {2: 8.5e-3, 4: 9.0e-3},
}

#: Table 3: "Drone 2/4: Saturation Violations (%)".
SATURATION_VIOLATION_PCT = {
    "SIDO": {2: 0.0, 4: 0.0},
    "IDO": {2: 12.5, 4: 15.3},
    "COM": {2: 28.7, 4: 30.2},
}

#: "estimation errors D~_i reaching zero within approximately 0.5 seconds" (SIDO and IDO).
DTILDE_CONVERGENCE_TIME = 0.5

#: The drones the paper's tables report.
TABLE_DRONES = (2, 4)

#: Sentences of the paper the report quotes next to its measurements.
QUOTES = {
    "tracking": "The data shows that SIDO and IDO achieve errors on the order of 10⁻⁵ rad, "
                "significantly lower than COM’s 10⁻² rad",
    "saturation": "SIDO ensures no saturation violations due to its anti-saturation system, whereas "
                  "IDO and COM exhibit significant violations",
    "observer": "the finite-time disturbance observer in SIDO and IDO demonstrates rapid convergence, "
                "with estimation errors $\\tilde{D}_i$ reaching zero within approximately 0.5 seconds",
    "bounds": "The control inputs for SIDO remain within saturation bounds throughout the simulation",
}
