/*
 * The two newlib system calls the firmware needs, _write and _exit, over Arm semihosting
 * ("Semihosting for AArch32 and AArch64", version 2): BKPT 0xAB traps to the debugger or to QEMU
 * (-semihosting-config enable=on,target=native), which serves the call on the host.
 *
 * Why not newlib's librdimon (--specs=rdimon.specs): its _write and _exit initialise newlib's
 * stdio (__sinit), which links malloc, free and sbrk into the firmware. These calls need no heap.
 */
#include <stddef.h>
#include <stdint.h>

#include "semihosting.h"

/* Operation numbers and the exit reason, from the semihosting specification. */
#define SYS_OPEN 0x01
#define SYS_WRITE 0x05
#define SYS_EXIT_EXTENDED 0x20
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u
#define OPEN_MODE_W 4u /* fopen "w": ":tt" opened for writing is the host's stdout */
#define OPEN_MODE_A 8u /* fopen "a": ":tt" opened for appending is the host's stderr */

/* Host handles of stdout and stderr; -1 until semihosting_init(). */
static int host_handle[3] = {-1, -1, -1};

static int semihosting_call(int operation, const void *argument)
{
    register int r0 __asm("r0") = operation;
    register const void *r1 __asm("r1") = argument;
    __asm volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static int open_console(uintptr_t mode)
{
    static const char console[] = ":tt";
    const uintptr_t block[3] = {(uintptr_t)console, mode, sizeof console - 1u};
    return semihosting_call(SYS_OPEN, block);
}

void semihosting_init(void)
{
    host_handle[1] = open_console(OPEN_MODE_W);
    host_handle[2] = open_console(OPEN_MODE_A);
}

int _write(int fd, const void *data, size_t length)
{
    if (fd < 1 || fd > 2 || host_handle[fd] < 0) {
        return -1;
    }
    const uintptr_t block[3] = {(uintptr_t)host_handle[fd], (uintptr_t)data, length};
    const int not_written = semihosting_call(SYS_WRITE, block);
    return (int)length - not_written;
}

void _exit(int status)
{
    /* SYS_EXIT_EXTENDED passes the status on AArch32 too (plain SYS_EXIT cannot). */
    const uintptr_t block[2] = {ADP_STOPPED_APPLICATION_EXIT, (uintptr_t)status};
    for (;;) {
        (void)semihosting_call(SYS_EXIT_EXTENDED, block);
    }
}
