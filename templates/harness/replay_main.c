/*
 * A main() for fuzz_clutch.c without libFuzzer: runs the harness once on each
 * input file (or every file of each folder, in name order). Used for the
 * trace build that gen/checks/replay.py replays through the integer twin, for the
 * coverage build, and for runs under valgrind.
 *
 *   replay [-t TRACE] PATH...
 */
#define _DEFAULT_SOURCE 1 /* scandir, alphasort */
#include <dirent.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

int LLVMFuzzerInitialize(int *argc, char ***argv);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

#ifdef CLUTCH_FUZZ_TRACE
extern FILE *clutch_fuzz_trace;
#endif

static int run_file(const char *path)
{
    FILE *f = fopen(path, "rb");
    uint8_t *buf;
    long n;
    if (f == NULL) {
        perror(path);
        return 1;
    }
    if (fseek(f, 0L, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0L, SEEK_SET) != 0) {
        perror(path);
        fclose(f);
        return 1;
    }
    buf = malloc((size_t)n + 1U);
    if (buf == NULL || fread(buf, 1U, (size_t)n, f) != (size_t)n) {
        perror(path);
        free(buf);
        fclose(f);
        return 1;
    }
    fclose(f);
    LLVMFuzzerTestOneInput(buf, (size_t)n);
    free(buf);
    return 0;
}

static int run_path(const char *path)
{
    struct stat st;
    struct dirent **names;
    int n;
    int i;
    int rc = 0;
    if (stat(path, &st) != 0) {
        perror(path);
        return 1;
    }
    if (!S_ISDIR(st.st_mode)) {
        return run_file(path);
    }
    n = scandir(path, &names, NULL, alphasort);
    if (n < 0) {
        perror(path);
        return 1;
    }
    for (i = 0; i < n; i++) {
        if (names[i]->d_name[0] != '.') {
            size_t len = strlen(path) + strlen(names[i]->d_name) + 2U;
            char *full = malloc(len);
            if (full == NULL) {
                return 1;
            }
            snprintf(full, len, "%s/%s", path, names[i]->d_name);
            rc |= run_file(full);
            free(full);
        }
        free(names[i]);
    }
    free(names);
    return rc;
}

int main(int argc, char **argv)
{
    int i = 1;
    int rc = 0;
    const char *trace = NULL;
    if (argc > 2 && strcmp(argv[1], "-t") == 0) {
        trace = argv[2];
        i = 3;
    }
    LLVMFuzzerInitialize(&argc, &argv);
#ifdef CLUTCH_FUZZ_TRACE
    if (trace != NULL) {
        clutch_fuzz_trace = fopen(trace, "w");
        if (clutch_fuzz_trace == NULL) {
            perror(trace);
            return 1;
        }
    }
#else
    (void)trace;
#endif
    for (; i < argc; i++) {
        rc |= run_path(argv[i]);
    }
#ifdef CLUTCH_FUZZ_TRACE
    if (clutch_fuzz_trace != NULL) {
        fclose(clutch_fuzz_trace);
    }
#endif
    return rc;
}
