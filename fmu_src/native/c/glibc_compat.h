/* Link against the oldest glibc symbol versions, so that the binary loads on old Linux
 * distributions too. pow (GLIBC_2.29), hypot (GLIBC_2.35) and memcpy (GLIBC_2.14) got new
 * version tags when glibc dropped their SVID error-handling wrappers; the old tags call the
 * same implementations. Included by every source file, before any call. */
#ifndef FIVEBAR_GLIBC_COMPAT_H
#define FIVEBAR_GLIBC_COMPAT_H

#if defined(__linux__) && defined(__x86_64__) && defined(__GNUC__)
__asm__(".symver pow,pow@GLIBC_2.2.5");
__asm__(".symver hypot,hypot@GLIBC_2.2.5");
__asm__(".symver memcpy,memcpy@GLIBC_2.2.5");
#endif

#endif
