add_library(pip_core STATIC
  src/resample.cpp
  src/samples.cpp
  src/polynomial.cpp
  src/collision.cpp
  src/grid.cpp
  src/lattice.cpp
  src/risk.cpp
)
set_target_properties(pip_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_include_directories(pip_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
find_package(Threads REQUIRED)  # collision_probability's threads
target_link_libraries(pip_core PUBLIC Eigen3::Eigen Threads::Threads)
# Bit-for-bit parity with the NumPy twins: no fused multiply-add contraction, no fast-math.
target_compile_options(pip_core PUBLIC -ffp-contract=off)
if(CMAKE_BUILD_TYPE STREQUAL "Release")
  target_compile_options(pip_core PRIVATE -O3)
endif()
if(PIP_SANITIZE)
  target_compile_options(pip_core PUBLIC -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  target_link_options(pip_core PUBLIC -fsanitize=address,undefined)
endif()
if(PIP_PORTABLE)
  # PIP_NO_MULTIVERSION: pip/simd.hpp's target_clones and x86 dispatch off; PIP_GRID_NO_SIMD: grid.cpp's AVX-512.
  target_compile_definitions(pip_core PUBLIC PIP_NO_MULTIVERSION PIP_GRID_NO_SIMD)
endif()
if(PIP_BUILD_DRIVER)
  add_subdirectory(tests)
endif()
