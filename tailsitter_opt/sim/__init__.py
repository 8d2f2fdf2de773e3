"""Closed-loop simulation, one concept per module.

``setpoints`` (command sources), ``reference`` (reference trajectories), ``scenarios`` (what is
flown), ``controller`` (the paper's control law), ``turbulence`` (Dryden gusts), ``engine`` (the
period Function and its rollouts), ``result`` (``SimResult``), ``simulator`` (``simulate`` as
named stages, ``simulate_batch``).
"""
