/* The few pieces of JSON the native controllers read from their resources/gains.json:
 * lists of numbers under a key. Not a JSON parser: the file is the design's
 * (design/fmu_writer.py, design/robot_fmu_writer.py), and whatever these do not find is
 * refused by the caller with the reason. Shared by the five-bar's controller_model.c and any
 * robot's robot_controller.c. */
#ifndef FIVEBAR_JSON_NUMBERS_H
#define FIVEBAR_JSON_NUMBERS_H

/* s past any JSON white space */
const char *json_skip_space(const char *s);

/* s past the character c (after any space), or NULL when the next character is another */
const char *json_expect(const char *s, char c);

/* the text just after the first "key" (quoted) in text, or NULL when there is none */
const char *json_find_key(const char *text, const char *key);

/* s at "[x1, ..., xn]" (after any space): exactly n numbers into out; the text after the ']',
 * or NULL when it is not n numbers (s NULL gives NULL) */
const char *json_numbers(const char *s, int n, double *out);

/* s at "[[..cols..], ... rows]": rows x cols numbers into out, row-major; the text after the
 * last ']', or NULL (s NULL gives NULL) */
const char *json_number_rows(const char *s, int rows, int cols, double *out);

#endif
