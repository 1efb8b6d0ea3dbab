"""Face masks of the uv stage (``mask=facer|file|none|ellipse``), in core because two uv plugins
offer them: ``pixel3dmm`` and ``folder`` (``plugins/imports/uv_folder.py``), both through
:class:`~vggtface.masks.params.MaskParams`. Heavy packages (pyfacer, torch, cv2) are imported
inside the functions that use them.
"""
