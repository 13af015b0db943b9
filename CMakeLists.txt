cmake_minimum_required(VERSION 3.18...3.31)
# scikit-build-core passes the name and version; a plain CMake build (tools/cross_aarch64.sh) reads pyproject.toml.
if(NOT DEFINED SKBUILD_PROJECT_NAME)
  set(SKBUILD_PROJECT_NAME pip_native)
endif()
if(NOT DEFINED SKBUILD_PROJECT_VERSION)
  file(STRINGS "${CMAKE_CURRENT_SOURCE_DIR}/pyproject.toml" _pip_version_line REGEX "^version = " LIMIT_COUNT 1)
  string(REGEX REPLACE "^version = \"([^\"]*)\".*" "\\1" SKBUILD_PROJECT_VERSION "${_pip_version_line}")
endif()
project(${SKBUILD_PROJECT_NAME} VERSION ${SKBUILD_PROJECT_VERSION} LANGUAGES CXX)

option(PIP_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
# The compiler's baseline instruction set only: no function multiversioning (PIP_MULTIVERSION) and no hand-written
# x86 kernels chosen at run time (AVX-512), so that a baseline x86-64 build can be measured. Results are the same.
option(PIP_PORTABLE "Build without multiversioning and without the hand-written x86 SIMD kernels" OFF)
# Off: only the C++ core (pip_core), no Python or pybind11 needed (the aarch64 cross build of the test driver).
option(PIP_BUILD_PYTHON "Build the Python extension module _core" ON)
# pip_driver (cpp/tests): checks every kernel against golden outputs of the NumPy twins (tests/data/golden).
option(PIP_BUILD_DRIVER "Build the C++ test driver pip_driver" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

if(PIP_BUILD_PYTHON)
  find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)
  find_package(pybind11 CONFIG REQUIRED)
else()
  find_package(Python COMPONENTS Interpreter)  # optional: it finds the cmeel-eigen headers (third_party/eigen.cmake)
endif()
include(third_party/eigen.cmake)

add_subdirectory(cpp)

if(NOT PIP_BUILD_PYTHON)
  return()
endif()

python_add_library(_core MODULE WITH_SOABI
  cpp/bindings/module.cpp
  cpp/bindings/resample.cpp
  cpp/bindings/samples.cpp
  cpp/bindings/polynomial.cpp
  cpp/bindings/collision.cpp
  cpp/bindings/grid.cpp
  cpp/bindings/lattice.cpp
  cpp/bindings/risk.cpp
)
target_link_libraries(_core PRIVATE pip_core pybind11::headers)
target_compile_definitions(_core PRIVATE PIP_NATIVE_VERSION="${PROJECT_VERSION}")
install(TARGETS _core DESTINATION pip_native)
