cmake_minimum_required(VERSION 3.18...3.31)
project(${SKBUILD_PROJECT_NAME} VERSION ${SKBUILD_PROJECT_VERSION} LANGUAGES CXX)

option(PIP_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)
include(third_party/eigen.cmake)

add_subdirectory(cpp)

python_add_library(_core MODULE WITH_SOABI
  cpp/bindings/module.cpp
  cpp/bindings/resample.cpp
  cpp/bindings/samples.cpp
  cpp/bindings/polynomial.cpp
  cpp/bindings/collision.cpp
  cpp/bindings/grid.cpp
  cpp/bindings/lattice.cpp
)
target_link_libraries(_core PRIVATE pip_core pybind11::headers)
target_compile_definitions(_core PRIVATE PIP_NATIVE_VERSION="${PROJECT_VERSION}")
install(TARGETS _core DESTINATION pip_native)
