"""hmodquad: H-ModQuad modular multi-rotors, from the paper's equations to flight.

The C core in ``firmware/core`` makes every decision a module makes; this
package reaches it through ctypes. Start with :func:`hmodquad.structure.build`.
"""

__version__ = "0.1.0"
