/*
 * sitl_cpu.h: included first in every translation unit of the firmware in the
 * loop (-include). The firmware's idle hook ends in the Cortex-M4's `wfi`
 * (wait for interrupt: the CPU sleeps until the next interrupt). Natively the
 * assembler gets a macro of that name that calls the lockstep instead
 * (sitl_wfi.S: every register preserved), so the firmware's own idle hook is
 * where a module waits for the bridge's next tick or radio packet.
 */
#ifndef SITL_CPU_H
#define SITL_CPU_H
__asm__(".ifndef sitl_wfi_macro_defined\n"
        ".set sitl_wfi_macro_defined, 1\n"
        ".macro wfi\n"
        "  call sitl_wfi_trampoline\n"
        ".endm\n"
        ".endif\n");
#endif
