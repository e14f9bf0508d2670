"""The few definitions that more than one of the four packages needs in the same form.

- :mod:`tb3_common.angles`: the one angle wrap (``wrap_angle``) that drivers, the estimator,
  the emulator and the bridge all use.
- :mod:`tb3_common.zenoh_shared`: the Zenoh session configuration from flags and the
  ``NS/sim/ground_truth`` payload, spoken alike by ``python -m firmware_sim`` and ``tb3-bridge``.
- :mod:`tb3_common.arguments`: command-line value types both commands parse alike (``--robots``).

It sits below every other package (docs/architecture.md): it imports none of them, and each
of them may import it. firmware_sim may not import the bridge, so what the two processes must
agree on lives here rather than in either.
"""

__all__: list[str] = []
