"""Every benchmark of the project, each run as ``vggtface bench NAME [ARGS]``.

One module per benchmark with a ``main(argv) -> int``, registered as an entry point of the group
``vggtface.bench`` (pyproject.toml): ``synthetic`` (the solvers on the synthetic families),
``vggt`` (VGGT speed and memory), ``pipeline`` (seconds per stage, store costs), ``batch``
(`vggtface run` in a loop against `vggtface batch`), ``frames`` (the frames stage on the
development data), ``texture-report`` (the texture stage and the report). Tools beside the
runner, not plugins: they drive the pipeline and the synthetic generators (vggtface.synth) and
take plugins by name from the registry; a bench imports a plugin module only to reach what no
plugin's ``run`` shows (a network with random weights, a solver's problem), each such import
listed with its reason in tests/test_layers.py. Nothing else in ``vggtface`` imports a bench.
"""
