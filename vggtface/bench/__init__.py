"""Benchmarks behind ``vggtface bench``: synthetic solver families, VGGT memory/speed.

Tools, not plugins: they drive the pipeline and the synthetic generators. Entry points in the
group ``vggtface.bench`` name a ``main(argv) -> int`` each.
"""
