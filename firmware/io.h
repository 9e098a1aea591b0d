/*
 * io.h: the harness's file access, the same calls on the host (io_host.c, stdio) and on the
 * target (io_semihost.c, Arm semihosting: the debugger or QEMU opens the host's files).
 */
#ifndef FW_IO_H
#define FW_IO_H

#include <stddef.h>

int io_open(const char *path, int write); /* a handle >= 0, or -1 */
size_t io_read(int h, void *buf, size_t n);  /* bytes read */
size_t io_write(int h, const void *buf, size_t n); /* bytes written */
void io_close(int h);
void io_puts(const char *s);  /* a line of text to the console */
void io_exit(int code);       /* end the program (0: success) */

#endif /* FW_IO_H */
