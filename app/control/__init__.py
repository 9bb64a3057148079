"""The cell's state owner and its commands: the `Controller` (frame loop, dispatch, publishing), the typed
commands it accepts (`app.control.commands`) and its parts (tuning, vocabulary, recordings, statistics).
"""
