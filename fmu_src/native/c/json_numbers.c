/* See json_numbers.h. */
#include "json_numbers.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

const char *json_skip_space(const char *s) {
    while (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r') s++;
    return s;
}

const char *json_expect(const char *s, char c) {
    s = json_skip_space(s);
    return *s == c ? s + 1 : NULL;
}

const char *json_find_key(const char *text, const char *key) {
    char quoted[64];
    int n = snprintf(quoted, sizeof quoted, "\"%s\"", key);
    if (n < 0 || (size_t)n >= sizeof quoted) return NULL; /* no key of ours is that long */
    const char *s = strstr(text, quoted);
    return s == NULL ? NULL : s + n;
}

const char *json_numbers(const char *s, int n, double *out) {
    if (s) s = json_expect(s, '[');
    for (int j = 0; s && j < n; j++) {
        if (j > 0) s = json_expect(s, ',');
        if (s == NULL) break;
        const char *start = json_skip_space(s);
        char *end;
        out[j] = strtod(start, &end);
        s = end == start ? NULL : end;
    }
    return s ? json_expect(s, ']') : NULL;
}

const char *json_number_rows(const char *s, int rows, int cols, double *out) {
    if (s) s = json_expect(s, '[');
    for (int i = 0; s && i < rows; i++) {
        if (i > 0) s = json_expect(s, ',');
        s = json_numbers(s, cols, out + i * cols);
    }
    return s ? json_expect(s, ']') : NULL;
}
