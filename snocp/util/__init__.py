"""The bottom layer: what every other layer uses and nothing of snocp's: artifact files and
their locks, progress bars, clean interrupts, one-line errors, importing the user's code."""
