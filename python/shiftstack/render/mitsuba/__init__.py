"""Everything that calls Mitsuba 3 lives in this subpackage.

`variant` picks and activates a Mitsuba variant, `scenes` builds the built-in scenes, and
`driver.MitsubaRenderer` renders shifted frames with depth, normal and albedo.
"""

from .variant import VARIANTS, choose_variant

__all__ = ["VARIANTS", "choose_variant"]
