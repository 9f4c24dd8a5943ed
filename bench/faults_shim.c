/* faults_shim.c - LD_PRELOAD library for the fault campaign (bench/faults.py): kills the twin with SIGKILL in the
 * middle of a write to its calibration storage file, so a save is interrupted at an exact, seeded point.
 *
 *   PN_FAULT_STORAGE=FILE     the storage file whose writes are counted (matched by device and inode)
 *   PN_FAULT_KILL_AT=K        the K-th pwrite to FILE (1-based, counted from process start) is cut: 0 = never
 *   PN_FAULT_KILL_BYTES=M     bytes of that write that reach the file before the kill (-1 = all of them)
 *   PN_FAULT_LOG=1            one line per counted write on stderr: "[faultshim] pwrite #K off=O n=N"
 *
 * Built by bench/faults.py with the host gcc into build/faults/; never linked into the firmware. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <unistd.h>

typedef ssize_t (*pwrite_fn)(int, const void *, size_t, off_t);

static long n_writes;

static int is_storage(int fd)
{
    const char *path = getenv("PN_FAULT_STORAGE");
    struct stat a, b;
    if (!path || fstat(fd, &a) != 0 || stat(path, &b) != 0) return 0;
    return a.st_dev == b.st_dev && a.st_ino == b.st_ino;
}

static ssize_t cut_write(pwrite_fn real, int fd, const void *buf, size_t n, off_t off)
{
    if (!is_storage(fd)) return real(fd, buf, n, off);
    long k = ++n_writes;
    const char *log = getenv("PN_FAULT_LOG");
    if (log && *log == '1') {
        fprintf(stderr, "[faultshim] pwrite #%ld off=%lld n=%zu\n", k, (long long)off, n);
        fflush(stderr);
    }
    const char *at = getenv("PN_FAULT_KILL_AT");
    if (!at || atol(at) != k) return real(fd, buf, n, off);
    const char *bytes = getenv("PN_FAULT_KILL_BYTES");
    long m = bytes ? atol(bytes) : -1;
    size_t part = (m < 0 || (size_t)m > n) ? n : (size_t)m;
    if (part) real(fd, buf, part, off);
    raise(SIGKILL); /* power loss: nothing after this byte reaches the file */
    return -1;
}

ssize_t pwrite(int fd, const void *buf, size_t n, off_t off)
{
    static pwrite_fn real;
    if (!real) real = (pwrite_fn)dlsym(RTLD_NEXT, "pwrite");
    return cut_write(real, fd, buf, n, off);
}

ssize_t pwrite64(int fd, const void *buf, size_t n, off_t off)
{
    static pwrite_fn real;
    if (!real) real = (pwrite_fn)dlsym(RTLD_NEXT, "pwrite64");
    return cut_write(real, fd, buf, n, off);
}
