"""hmodquad.sim: the structure's physics and the bridge to simulated modules.

Empty in this release: the simulator is its own piece of work (see the README's
roadmap). It will fly the same C core, through :mod:`hmodquad._native`.
"""
