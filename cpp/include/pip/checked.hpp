// Checked integer arithmetic and allocation limits: every size, count, index and product that comes from a caller
// goes through these before it sizes a buffer or moves a pointer. Errors are exceptions the binding maps to Python:
// std::overflow_error -> OverflowError, pip::allocation_error -> MemoryError, std::invalid_argument -> ValueError.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <new>
#include <sstream>
#include <stdexcept>
#include <string>

#if defined(__unix__) || defined(__APPLE__)
#include <unistd.h>
#endif

namespace pip {

//! An output that this machine cannot hold: MemoryError with a message (std::bad_alloc carries none).
class allocation_error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

namespace detail {
template <typename... Parts>
std::string concat(const Parts&... parts) {
  std::ostringstream os;
  (os << ... << parts);
  return os.str();
}
}  // namespace detail

//! a * b, or std::overflow_error naming what the product counts.
inline std::int64_t checked_mul(const char* what, std::int64_t a, std::int64_t b) {
  std::int64_t r;
  if (__builtin_mul_overflow(a, b, &r))
    throw std::overflow_error(detail::concat(what, ": ", a, " x ", b, " overflows int64 (at most ",
                                             std::numeric_limits<std::int64_t>::max(), ")"));
  return r;
}

//! a + b, or std::overflow_error naming what the sum counts.
inline std::int64_t checked_add(const char* what, std::int64_t a, std::int64_t b) {
  std::int64_t r;
  if (__builtin_add_overflow(a, b, &r))
    throw std::overflow_error(detail::concat(what, ": ", a, " + ", b, " overflows int64 (at most ",
                                             std::numeric_limits<std::int64_t>::max(), ")"));
  return r;
}

//! Bytes of physical memory (0 when unknown): no output may be larger.
inline std::uint64_t physical_memory_bytes() {
#if defined(_SC_PHYS_PAGES) && defined(_SC_PAGESIZE)
  static const std::uint64_t bytes = [] {
    const long pages = sysconf(_SC_PHYS_PAGES), page = sysconf(_SC_PAGESIZE);
    return pages > 0 && page > 0 ? static_cast<std::uint64_t>(pages) * static_cast<std::uint64_t>(page)
                                 : std::uint64_t{0};
  }();
  return bytes;
#else
  return 0;
#endif
}

//! Bytes of memory available now (Linux MemAvailable; physical memory elsewhere). Read only for requests of more
//! than kLargeRequest bytes, so the common small outputs cost no system call.
constexpr std::uint64_t kLargeRequest = std::uint64_t{1} << 30;

inline std::uint64_t available_memory_bytes() {
#if defined(__linux__)
  if (std::FILE* f = std::fopen("/proc/meminfo", "r")) {
    char line[256];
    unsigned long long kb = 0;
    bool found = false;
    while (std::fgets(line, sizeof line, f))
      if (std::sscanf(line, "MemAvailable: %llu kB", &kb) == 1) {
        found = true;
        break;
      }
    std::fclose(f);
    if (found) return static_cast<std::uint64_t>(kb) * 1024u;
  }
#endif
  return physical_memory_bytes();
}

//! Refuses an output of `count` elements of `elem_size` bytes whose size overflows, or exceeds PTRDIFF_MAX or the
//! memory available: pip::allocation_error (MemoryError) naming the output, before anything is allocated.
inline void require_allocatable(const char* what, std::int64_t count, std::size_t elem_size) {
  if (count < 0) throw std::overflow_error(detail::concat(what, ": negative size ", count));
  std::uint64_t bytes;
  const std::uint64_t limit = static_cast<std::uint64_t>(std::numeric_limits<std::ptrdiff_t>::max());
  if (__builtin_mul_overflow(static_cast<std::uint64_t>(count), static_cast<std::uint64_t>(elem_size), &bytes) ||
      bytes > limit)
    throw allocation_error(
        detail::concat(what, ": ", count, " entries of ", elem_size, " bytes overflow the address space"));
  if (bytes <= kLargeRequest) return;
  const std::uint64_t avail = available_memory_bytes();
  if (avail != 0 && bytes > avail)
    throw allocation_error(detail::concat(what, ": ", count, " entries (", bytes, " bytes) exceed the ", avail,
                                          " bytes of memory available"));
}

//! rows x cols entries of elem_size bytes: checked product, then require_allocatable.
inline void require_allocatable(const char* what, std::int64_t rows, std::int64_t cols, std::size_t elem_size) {
  require_allocatable(what, checked_mul(what, rows, cols), elem_size);
}

}  // namespace pip
