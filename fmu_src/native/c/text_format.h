/* Messages formatted as the Python model formats them (see messages.h for the fields). */
#ifndef FIVEBAR_TEXT_FORMAT_H
#define FIVEBAR_TEXT_FORMAT_H

#include <stddef.h>

#include "portable.h"

#define MESSAGE_CAPACITY 2048

/* Expand a messages.h template into out (always NUL-terminated, truncated if too long). */
void format_message(char *out, size_t size, const char *template_, ...);

/* Python's repr(float): the shortest text that reads back as x. */
void format_repr(char *out, size_t size, double x);

#endif
