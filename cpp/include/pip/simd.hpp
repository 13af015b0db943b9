// Function multiversioning for hot loops: GCC and clang compile a function marked PIP_MULTIVERSION once per
// listed instruction set and pick the best at load time (ifunc), so a wheel built for baseline x86-64 still uses
// AVX2 / AVX-512 where the CPU has them. Loops inside must be written so that the compiler can vectorise them.
// Results do not depend on the version chosen: -ffp-contract=off keeps a*b+c as two rounded operations.
#pragma once

#if defined(__x86_64__) && defined(__linux__) && (defined(__GNUC__) || defined(__clang__)) && \
    !defined(PIP_NO_MULTIVERSION)
#define PIP_MULTIVERSION __attribute__((target_clones("default", "avx2", "avx512f")))
// Hand-written kernels for one instruction set, chosen at run time with __builtin_cpu_supports.
#define PIP_HAVE_X86_DISPATCH 1
#include <immintrin.h>
#else
#define PIP_MULTIVERSION
#define PIP_HAVE_X86_DISPATCH 0
#endif

#if defined(__GNUC__) || defined(__clang__)
#define PIP_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define PIP_ALWAYS_INLINE inline
#endif
