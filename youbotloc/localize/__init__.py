"""Map-based localization: a map of keyframes with 3D local features, and PnP against it."""

from youbotloc.localize.api import REJECT_REASONS, GeometricFix, Localizer

__all__ = ["REJECT_REASONS", "GeometricFix", "Localizer"]
