"""The two kinds of failure kept apart.

Bad input raises :class:`ValueError` (the message names the argument and what was received).
Valid input that is too weak to calibrate raises :class:`CalibrationError`, whose message says
what is missing and how to recover.
"""


class CalibrationError(RuntimeError):
    """The data are valid but do not determine a calibration.

    The message says what is missing and what the user can change (e.g. "cameras c3, c7 share no
    wand frames with the rest: wave the wand where they overlap").
    """
