/* Python-compatible number formatting for the log messages (messages.h). */
#include "text_format.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void format_repr(char *out, size_t size, double x) {
    if (isnan(x)) { snprintf(out, size, "nan"); return; }
    if (isinf(x)) { snprintf(out, size, x > 0 ? "inf" : "-inf"); return; }
    if (x == 0.0) { snprintf(out, size, signbit(x) ? "-0.0" : "0.0"); return; }
    char e[40];
    int precision;
    for (precision = 1; precision <= 17; precision++) { /* shortest round-trip digits */
        snprintf(e, sizeof e, "%.*e", precision - 1, x);
        if (strtod(e, NULL) == x) break;
    }
    /* e is [-]d[.ddd]e[+-]XX: split into sign, digits and decimal exponent */
    const char *p = e;
    int negative = (*p == '-');
    if (negative) p++;
    char digits[24];
    size_t n = 0;
    for (; *p && *p != 'e'; p++) if (*p != '.' && n < sizeof digits - 1) digits[n++] = *p;
    digits[n] = '\0';
    int exponent = atoi(p + 1);
    char body[64];
    if (exponent >= -4 && exponent < 16) { /* Python's repr: positional notation here */
        char *b = body;
        if (exponent < 0) {
            b += sprintf(b, "0.");
            for (int k = 0; k < -exponent - 1; k++) *b++ = '0';
            sprintf(b, "%s", digits);
        } else {
            for (int k = 0; k <= exponent; k++) *b++ = (size_t)k < n ? digits[k] : '0';
            *b++ = '.';
            if ((size_t)exponent + 1 < n) sprintf(b, "%s", digits + exponent + 1);
            else sprintf(b, "0");
        }
    } else if (n > 1) {
        sprintf(body, "%c.%se%c%02d", digits[0], digits + 1, exponent < 0 ? '-' : '+',
                abs(exponent));
    } else {
        sprintf(body, "%ce%c%02d", digits[0], exponent < 0 ? '-' : '+', abs(exponent));
    }
    snprintf(out, size, "%s%s", negative ? "-" : "", body);
}

/* format(x, ".Ng"): C's %g except that a NaN has no sign */
static void format_g(char *out, size_t size, int precision, double x) {
    if (isnan(x)) snprintf(out, size, "nan");
    else snprintf(out, size, "%.*g", precision, x);
}

void format_message(char *out, size_t size, const char *template_, ...) {
    va_list args;
    va_start(args, template_);
    size_t used = 0;
    char field[MESSAGE_CAPACITY];
    for (const char *t = template_; *t && used + 1 < size; t++) {
        const char *text = NULL;
        if (*t == '{') {
            const char *close = strchr(t, '}');
            if (close) {
                if (t[1] == 'r' && close == t + 2) {
                    format_repr(field, sizeof field, va_arg(args, double));
                } else if (t[1] == 'g') {
                    format_g(field, sizeof field, atoi(t + 2), va_arg(args, double));
                } else if (t[1] == 's' && close == t + 2) {
                    snprintf(field, sizeof field, "%s", va_arg(args, const char *));
                } else if (t[1] == 'q' && close == t + 2) {
                    snprintf(field, sizeof field, "'%s'", va_arg(args, const char *));
                } else if (t[1] == 'd' && close == t + 2) {
                    snprintf(field, sizeof field, "%d", va_arg(args, int));
                } else {
                    close = NULL;
                }
                if (close) { text = field; t = close; }
            }
        }
        if (text == NULL) { out[used++] = *t; continue; }
        size_t length = strlen(text);
        if (length > size - 1 - used) length = size - 1 - used;
        memcpy(out + used, text, length);
        used += length;
    }
    out[used] = '\0';
    va_end(args);
}
