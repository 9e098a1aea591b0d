/* io_host.c: the harness's file access on the host (stdio). */
#include <stdio.h>
#include <stdlib.h>

#include "io.h"

#define N_FILES 4
static FILE *files[N_FILES];

int io_open(const char *path, int write) {
    int h;
    for (h = 0; h < N_FILES; ++h)
        if (files[h] == NULL) {
            files[h] = fopen(path, write ? "wb" : "rb");
            return files[h] ? h : -1;
        }
    return -1;
}
size_t io_read(int h, void *buf, size_t n) { return fread(buf, 1, n, files[h]); }
size_t io_write(int h, const void *buf, size_t n) { return fwrite(buf, 1, n, files[h]); }
void io_close(int h) {
    fclose(files[h]);
    files[h] = NULL;
}
void io_puts(const char *s) { puts(s); }
void io_exit(int code) { exit(code); }
