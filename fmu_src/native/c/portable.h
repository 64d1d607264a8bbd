/* Included by every source file first: the same results and the same binary needs on any
 * platform.
 * - No contraction of a * b + c into a fused multiply-add (clang contracts by default; the
 *   build passes -ffp-contract=off to gcc): the C rounds as the Python model does.
 * - With FIVEBAR_OLDEST_GLIBC (the project's build defines it) on Linux x86-64, link
 *   against the oldest glibc symbol versions, so that the shipped binary loads on old
 *   distributions too: pow (GLIBC_2.29), hypot (GLIBC_2.35) and memcpy (GLIBC_2.14) got new
 *   version tags when glibc dropped their SVID error-handling wrappers; the old tags call
 *   the same implementations. Off by default: a build that does not link libm explicitly
 *   (fmpy's CMake project) could not resolve the versioned names.
 */
#ifndef FIVEBAR_PORTABLE_H
#define FIVEBAR_PORTABLE_H

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

#if defined(FIVEBAR_OLDEST_GLIBC) && defined(__linux__) && defined(__x86_64__) && \
    defined(__GNUC__)
__asm__(".symver pow,pow@GLIBC_2.2.5");
__asm__(".symver hypot,hypot@GLIBC_2.2.5");
__asm__(".symver memcpy,memcpy@GLIBC_2.2.5");
#endif

#endif
