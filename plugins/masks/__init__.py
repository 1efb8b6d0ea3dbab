"""Face masks of the uv stage (``mask=facer|file|none``): not a plugin, a helper package.

The one sanctioned plugin-to-plugin dependency: the uv plugins ``pixel3dmm`` and ``folder``
(``plugins/imports/uv_folder.py``) both offer these mask methods through :class:`MaskParams`.
This package imports only core modules (``vggtface.*``), never another plugin.
"""
