// Memory helpers shared by the kernels that write large fresh outputs.
#pragma once

#include <cstddef>
#include <cstdint>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace pip {

//! The bytes [begin, end) that an array of n elements of `elem` bytes at p covers (empty when n <= 0), named
//! for error messages: for the kernels that write outputs while they read their inputs.
struct ByteRange {
  const char* name;
  std::uintptr_t begin, end;
};

inline ByteRange byte_range(const char* name, const void* p, std::ptrdiff_t n, std::size_t elem) {
  const auto a = reinterpret_cast<std::uintptr_t>(p);
  return ByteRange{name, a, n > 0 ? a + static_cast<std::uintptr_t>(n) * elem : a};
}

//! Whether two ranges share a byte (an empty range shares none).
inline bool ranges_overlap(const ByteRange& u, const ByteRange& v) {
  return u.begin < u.end && v.begin < v.end && u.begin < v.end && v.begin < u.end;
}

//! Asks Linux for transparent huge pages over the whole 2 MB pages inside [p, p + bytes): a hint, failure is
//! harmless. Fresh memory costs a page fault per page on first touch; huge pages make those 512 times fewer.
inline void advise_huge_pages(void* p, std::size_t bytes) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  constexpr std::uintptr_t huge = std::uintptr_t{2} << 20;
  const std::uintptr_t a = (reinterpret_cast<std::uintptr_t>(p) + huge - 1) & ~(huge - 1);
  const std::uintptr_t b = (reinterpret_cast<std::uintptr_t>(p) + bytes) & ~(huge - 1);
  if (b > a) madvise(reinterpret_cast<void*>(a), b - a, MADV_HUGEPAGE);
#else
  (void)p;
  (void)bytes;
#endif
}

}  // namespace pip
