/*
 * Reset and fault handling for a Cortex-M4F on the QEMU machine mps2-an386 (see mps2_an386.ld).
 *
 * Reset_Handler enables the FPU, initialises .data and .bss, opens the semihosting console and
 * runs main(); exit() reports main's status to the debugger or emulator (semihosting.c: QEMU
 * exits with it). Any fault prints its exception number and exits with status 128 + it.
 * Interrupts are never enabled, so the vector table stops after the 16 core exceptions.
 */
#define _POSIX_C_SOURCE 200112L /* write() and _exit() under -std=c99 */

#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "semihosting.h"

int main(void);

void Reset_Handler(void);
void Fault_Handler(void);

/* Symbols of the linker script. */
extern uint32_t __data_load__, __data_start__, __data_end__, __bss_start__, __bss_end__, __stack_top__;

/* Coprocessor Access Control Register; CP10 and CP11 are the FPU (ARMv7-M ARM, B3.2.20). */
#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)
#define CPACR_CP10_CP11_FULL (0xFu << 20)

/* ARMv7-M vector table (ARMv7-M ARM, B1.5.3): the initial stack pointer, then the handlers. */
__attribute__((section(".vectors"), used)) static const uintptr_t vectors[16] = {
    (uintptr_t)&__stack_top__,
    (uintptr_t)Reset_Handler,
    (uintptr_t)Fault_Handler, /* NMI */
    (uintptr_t)Fault_Handler, /* HardFault */
    (uintptr_t)Fault_Handler, /* MemManage */
    (uintptr_t)Fault_Handler, /* BusFault */
    (uintptr_t)Fault_Handler, /* UsageFault, e.g. a float instruction with the FPU disabled */
    0, 0, 0, 0,
    (uintptr_t)Fault_Handler, /* SVCall */
    (uintptr_t)Fault_Handler, /* DebugMonitor */
    0,
    (uintptr_t)Fault_Handler, /* PendSV */
    (uintptr_t)Fault_Handler, /* SysTick */
};

void Reset_Handler(void)
{
    /* The FPU is off after reset: enable it before the first floating-point instruction, and
     * let the write complete before any follows (DSB, then ISB to refetch). Nothing above this
     * line may touch a float; this function has no float arithmetic at all. */
    SCB_CPACR |= CPACR_CP10_CP11_FULL;
    __asm volatile("dsb\n\tisb" ::: "memory");

    const size_t data_bytes = (size_t)((uintptr_t)&__data_end__ - (uintptr_t)&__data_start__);
    const size_t bss_bytes = (size_t)((uintptr_t)&__bss_end__ - (uintptr_t)&__bss_start__);
    memcpy(&__data_start__, &__data_load__, data_bytes);
    memset(&__bss_start__, 0, bss_bytes);

    semihosting_init();
    exit(main());
}

void Fault_Handler(void)
{
    uint32_t ipsr;
    __asm volatile("mrs %0, ipsr" : "=r"(ipsr));
    const uint32_t exception = ipsr & 0x1FFu;
    char message[] = "fault: exception 000\n";
    message[17] = (char)('0' + exception / 100u % 10u);
    message[18] = (char)('0' + exception / 10u % 10u);
    message[19] = (char)('0' + exception % 10u);
    (void)write(2, message, sizeof message - 1u);
    _exit((int)(128u + exception));
}
