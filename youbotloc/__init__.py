"""youbotloc: vision-based localization of a KUKA youBot, from drivers to a Jetson service."""

__version__ = "0.1.0"
