"""The shared kernel that every layer imports: the cell configuration (`core.config`), the errors that carry
one line for a person (`core.errors`) and the RGB-D frame with its directory format (`core.frame`).

It imports nothing of the project's layers (`pipeline/`, `robot/`, `sim/`, `app/`), so any of them can use it
without an import running upward.
"""
