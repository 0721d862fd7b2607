/* md.h - what the C hosts (host.c: FMI 2.0, host3.c: FMI 3.0) read from an unzipped FMU's modelDescription.xml:
 * the first key="value" attribute and a variable's value reference, by plain text search (the model
 * descriptions are the project's own, one attribute per key="value"). */
#ifndef FLEXARM_HOST_MD_H
#define FLEXARM_HOST_MD_H
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void read_md(const char *dir, char *md, size_t size) {
    char path[4096];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    FILE *fp = fopen(path, "r"); if (!fp) { perror(path); exit(1); }
    size_t n = fread(md, 1, size - 1, fp); md[n] = 0; fclose(fp);
}
static int attr(const char *md, const char *key, char *out, size_t n) { /* first key="value" */
    char pat[128]; snprintf(pat, sizeof pat, "%s=\"", key);
    const char *p = strstr(md, pat); if (!p) return -1;
    p += strlen(pat); const char *e = strchr(p, '"'); if (!e || (size_t)(e - p) >= n) return -1;
    memcpy(out, p, e - p); out[e - p] = 0; return 0;
}
static unsigned int vr_in(const char *md, const char *name) {
    char pat[128]; snprintf(pat, sizeof pat, "name=\"%s\"", name);
    const char *p = strstr(md, pat); char buf[32];
    if (!p || attr(p, "valueReference", buf, sizeof buf)) { fprintf(stderr, "no variable %s\n", name); exit(2); }
    return (unsigned int)strtoul(buf, NULL, 10);
}
#endif
