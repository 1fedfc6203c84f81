"""blindhex: a blind hexapod that walks rough ground on its servos' feedback alone."""

__version__ = "0.1.0"
