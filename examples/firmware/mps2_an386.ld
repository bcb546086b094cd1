/*
 * Memory map of the QEMU machine mps2-an386 (Arm MPS2 board, AN386 image: one Cortex-M4F).
 * Code runs from ZBT SSRAM1 at 0x00000000, where the core reads its vector table on reset;
 * data and the stack live in ZBT SSRAM2/3 at 0x20000000. QEMU loads the ELF with -kernel.
 * There is no heap: nothing here reserves one, and the tests check that no allocator is linked.
 */
MEMORY
{
    CODE (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

ENTRY(Reset_Handler)

SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text .text.*)
        *(.rodata .rodata.*)
    } > CODE

    .ARM.exidx :
    {
        *(.ARM.exidx .ARM.exidx.* .gnu.linkonce.armexidx.*)
    } > CODE

    .data :
    {
        __data_start__ = .;
        *(.data .data.*)
        . = ALIGN(4);
        __data_end__ = .;
    } > RAM AT > CODE
    __data_load__ = LOADADDR(.data);

    .bss (NOLOAD) :
    {
        __bss_start__ = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        __bss_end__ = .;
    } > RAM

    /* Full-descending stack from the top of RAM (AAPCS: 8-byte aligned). */
    __stack_top__ = ORIGIN(RAM) + LENGTH(RAM);
}
