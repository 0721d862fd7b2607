/* resource_folder.h - the resources folder a host names at instantiation, checked before the wrapper reads it.
 *
 * Both wrappers read <resources>/slavemodule.txt first and fail badly when it is not there: pythonfmu 0.7.0
 * calls a NULL slave class (SIGSEGV in the host), pythonfmu3 0.3.4 logs "Unable to find class" and leaves a
 * broken interpreter state behind. FMI 2.0 gives a file URI (RFC 3986/8089: file:///abs, file://localhost/abs
 * and file:/abs, %XX escapes; an absolute path is taken as it is; pythonfmu itself only drops "file://" and
 * decodes "%20"), FMI 3.0 a path. The
 * shims decode it here, refuse a location that is not a local folder holding slavemodule.txt with an error
 * naming it, and hand pythonfmu the folder in the one form it reads. Included by the shims (fmu_shim.c,
 * fmu_shim3.c). */
#ifndef FLEXARM_RESOURCE_FOLDER_H
#define FLEXARM_RESOURCE_FOLDER_H

#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* the folder of `location` (a file URI if `uri`, else a path) into out; 0 if it is not a local folder that
 * holds slavemodule.txt */
static int resource_folder(const char *location, int uri, char *out, size_t n) {
    const char *p = location;
    if (uri && p[0] == '/') {
        uri = 0;                                       /* a path where a URI belongs: taken as the path */
    } else if (uri) {
        if (!strncmp(p, "file://", 7)) {
            p += 7;
            if (!strncmp(p, "localhost/", 10)) p += 9;
            else if (*p != '/') return 0;             /* another host, or a relative path */
        } else if (!strncmp(p, "file:/", 6)) {
            p += 5;
        } else {
            return 0;
        }
    }
    size_t k = 0;
    for (; *p && k + 1 < n; p++) {
        if (uri && p[0] == '%' && isxdigit((unsigned char)p[1]) && isxdigit((unsigned char)p[2])) {
            char hex[3] = {p[1], p[2], '\0'};
            out[k++] = (char)strtol(hex, NULL, 16);
            p += 2;
        } else {
            out[k++] = *p;
        }
    }
    if (*p || k == 0) return 0;                        /* too long for out, or empty */
    out[k] = '\0';
    while (k > 1 && out[k - 1] == '/') out[--k] = '\0';
    char probe[4200];
    if ((size_t)snprintf(probe, sizeof probe, "%s/slavemodule.txt", out) >= sizeof probe) return 0;
    return access(probe, R_OK) == 0;
}

#endif
