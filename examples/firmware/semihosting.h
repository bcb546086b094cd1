/* Console output and exit status over Arm semihosting (semihosting.c). */
#ifndef SEMIHOSTING_H
#define SEMIHOSTING_H

#include <stddef.h>

/* Open the host's stdout and stderr; call once before the first write. */
void semihosting_init(void);

/* newlib's system calls: write(1 or 2, ...) and exit(status) end up here. */
int _write(int fd, const void *data, size_t length);
void _exit(int status) __attribute__((noreturn));

#endif /* SEMIHOSTING_H */
