"""Studies that run new simulations: convergence against the step, stiffness, the Otter, the precision of "verified".

Each module is one ``funnel-jax study`` command: it simulates (the driver, the verification, the
Jacobian of the closed loop) and writes its report, and it names the files it writes once
(``outputs``). The studies that only read datasets already written (the verified fractions, the
comparison table, every law at its tuned gains, the real boat) are in :mod:`funnel_jax.analysis`.

May import everything below it (the contract, ``model``, ``sim``, ``sweep``, ``analysis``);
``cli`` imports it, never the other way; ``tune`` and ``bench`` never import it.
"""
