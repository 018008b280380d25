"""The scaled units the optimisers see (in plain SI units Clarabel and ECOS failed on Problem 2
and called the thermal problem infeasible), shared by the SOCPs (``core.ocp``) and Problem 1
(``core.nlp``).

Each constant is the SI value of one scaled unit, so a scaled variable x stands for x * UNIT
in SI. Every coefficient of the scaled problems is then O(1e-2 .. 1e3).
"""

LETHARGY = 1e-2     # s/m per unit (s per 100 m: balances dt/ds against v in the cone (2))
SPEED = 10.0        # m/s per unit
ENERGY = 1e6        # J per unit (MJ): kinetic and battery energy
FORCE = 1e3         # N per unit (kN)
THETA = 100.0       # degC per unit
LOSS = 1e3          # W per unit (kW): node losses
POWER = 1e6         # W per unit (MW): the battery's open-circuit power P_oc
BALANCE = 1e3       # J per unit (kJ): the rows of the thermal network (17)
KINETIC_PRICE = 1e-7  # s per MJ of E_kin per node (tie-break, see ``ocp.kinetics``)
