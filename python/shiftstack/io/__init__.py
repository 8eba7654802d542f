"""Files: atomic writes, OpenEXR (whole and by rows), PNG, the stack directory format, and
importers of other renderers' frames."""
