/*
 * sitl.ld: the firmware's link-time tables, natively (added to the default
 * script). The firmware finds its parameters, log variables, deck drivers,
 * deck backends and event triggers between symbols its own linker script
 * defines (tools/make/F405/linker/sections_FLASH.ld); the same here.
 */
SECTIONS
{
  .sitl_tables : ALIGN(16)
  {
    _param_start = .;
    KEEP(*(.param))
    KEEP(*(.param.*))
    _param_stop = .;
    . = ALIGN(16);
    _log_start = .;
    KEEP(*(.log))
    KEEP(*(.log.*))
    _log_stop = .;
    . = ALIGN(16);
    _deckDriver_start = .;
    KEEP(*(.deckDriver))
    KEEP(*(.deckDriver.*))
    _deckDriver_stop = .;
    . = ALIGN(16);
    _deckBackend_start = .;
    KEEP(*(.deckBackend))
    KEEP(*(.deckBackend.*))
    _deckBackend_stop = .;
    . = ALIGN(16);
    _eventtrigger_start = .;
    KEEP(*(.eventtrigger))
    KEEP(*(.eventtrigger.*))
    _eventtrigger_stop = .;
  }
}
INSERT AFTER .data;

/*
 * param_logic.c's default values: a parameter in .data defaults to its
 * initial value, which the board keeps in flash at _sidata; natively a copy of
 * .data taken before main() stands there (sitl_cpu.c: sitlInitialData). A
 * parameter in read-only memory (between _stext and _etext) is its own default.
 */
_sidata = sitlInitialData;
_stext = ADDR(.text);
_etext = ADDR(.rodata) + SIZEOF(.rodata);
_sdata = ADDR(.data);
