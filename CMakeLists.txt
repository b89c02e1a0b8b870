cmake_minimum_required(VERSION 3.20)
project(darkhole VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "Header-only C++20 toolkit for coronagraph dark-hole wavefront control (pair-wise probing + EFC)")

set(DARKHOLE_TOP_LEVEL OFF)
if(CMAKE_SOURCE_DIR STREQUAL PROJECT_SOURCE_DIR)
  set(DARKHOLE_TOP_LEVEL ON)
endif()

option(DARKHOLE_BUILD_TESTS "Build the darkhole tests" ${DARKHOLE_TOP_LEVEL})
option(DARKHOLE_BUILD_EXAMPLES "Build the darkhole examples" ${DARKHOLE_TOP_LEVEL})
option(DARKHOLE_BUILD_BENCHMARKS "Build the darkhole benchmarks" ${DARKHOLE_TOP_LEVEL})
option(DARKHOLE_BUILD_PYTHON "Build the Python extension `darkhole` (pybind11) and its pytest suite" ${DARKHOLE_TOP_LEVEL})
option(DARKHOLE_BUILD_DOCS "Provide the target `docs` (Doxygen, Sphinx, Breathe, MyST) and its test" ${DARKHOLE_TOP_LEVEL})
option(DARKHOLE_WITH_IO "Provide darkhole::io (FITS through cfitsio, PNG through libpng)" ON)

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
# LBFGS++ (header-only, on Eigen; Debian: liblbfgspp-dev) minimises the model calibration's cost. It installs into
# the compiler's default include path and ships no CMake package, so its presence is all there is to check.
include(CheckIncludeFileCXX)
set(CMAKE_REQUIRED_INCLUDES ${EIGEN3_INCLUDE_DIRS})
check_include_file_cxx(LBFGS.h DARKHOLE_HAS_LBFGSPP)
unset(CMAKE_REQUIRED_INCLUDES)
if(NOT DARKHOLE_HAS_LBFGSPP)
  message(FATAL_ERROR "darkhole needs LBFGS++ (LBFGS.h; Debian: apt-get install liblbfgspp-dev)")
endif()

# FFTW (Debian: libfftw3-dev) carries the angular-spectrum propagation between a pupil and an out-of-pupil DM.
find_package(PkgConfig REQUIRED)
pkg_check_modules(FFTW3 REQUIRED IMPORTED_TARGET GLOBAL fftw3)

# BLAS and LAPACK (Debian: libopenblas-openmp-dev, liblapacke-dev for lapack.h) decompose EFC's Gram matrix:
# dsyevd's divide and conquer is 4x faster than Eigen's QR-based solver at SPHERE's 1300 actuators.
find_package(LAPACK REQUIRED)
set(CMAKE_REQUIRED_LIBRARIES LAPACK::LAPACK)
check_include_file_cxx(lapack.h DARKHOLE_HAS_LAPACK_H)
check_include_file_cxx(cblas.h DARKHOLE_HAS_CBLAS_H)
unset(CMAKE_REQUIRED_LIBRARIES)
if(NOT DARKHOLE_HAS_LAPACK_H OR NOT DARKHOLE_HAS_CBLAS_H)
  message(FATAL_ERROR "darkhole needs lapack.h and cblas.h (Debian: apt-get install liblapacke-dev libopenblas-openmp-dev)")
endif()

add_library(darkhole INTERFACE)
add_library(darkhole::darkhole ALIAS darkhole)
target_compile_features(darkhole INTERFACE cxx_std_20)
target_include_directories(darkhole INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(darkhole INTERFACE Eigen3::Eigen PkgConfig::FFTW3 LAPACK::LAPACK)
option(DARKHOLE_WITH_OPENMP "Run darkhole's kernels and Eigen's products on several threads (OpenMP)" ON)
if(DARKHOLE_WITH_OPENMP)
  find_package(OpenMP REQUIRED)
  target_link_libraries(darkhole INTERFACE OpenMP::OpenMP_CXX)
endif()

set(darkhole_targets darkhole)
if(DARKHOLE_WITH_IO)
  find_package(PNG REQUIRED)
  pkg_check_modules(CFITSIO REQUIRED IMPORTED_TARGET GLOBAL cfitsio)
  add_library(darkhole_io INTERFACE)
  add_library(darkhole::io ALIAS darkhole_io)
  set_target_properties(darkhole_io PROPERTIES EXPORT_NAME io)
  target_link_libraries(darkhole_io INTERFACE darkhole PNG::PNG PkgConfig::CFITSIO)
  list(APPEND darkhole_targets darkhole_io)
  # Room `experiment`: an experiment as data, read from TOML (toml++), run with the standard outputs and summary.json
  # (nlohmann-json).
  find_package(nlohmann_json REQUIRED)
  find_package(tomlplusplus REQUIRED)
  add_library(darkhole_experiment INTERFACE)
  add_library(darkhole::experiment ALIAS darkhole_experiment)
  set_target_properties(darkhole_experiment PROPERTIES EXPORT_NAME experiment)
  target_link_libraries(darkhole_experiment INTERFACE darkhole_io nlohmann_json::nlohmann_json tomlplusplus::tomlplusplus)
  list(APPEND darkhole_targets darkhole_experiment)
endif()

install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS ${darkhole_targets} EXPORT darkholeTargets)
set(DARKHOLE_CMAKE_DIR ${CMAKE_INSTALL_DATADIR}/cmake/darkhole)
install(EXPORT darkholeTargets NAMESPACE darkhole:: DESTINATION ${DARKHOLE_CMAKE_DIR})
configure_package_config_file(cmake/darkholeConfig.cmake.in ${PROJECT_BINARY_DIR}/darkholeConfig.cmake
  INSTALL_DESTINATION ${DARKHOLE_CMAKE_DIR})
write_basic_package_version_file(${PROJECT_BINARY_DIR}/darkholeConfigVersion.cmake
  COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
install(FILES ${PROJECT_BINARY_DIR}/darkholeConfig.cmake ${PROJECT_BINARY_DIR}/darkholeConfigVersion.cmake
  DESTINATION ${DARKHOLE_CMAKE_DIR})

# Tests and examples under AddressSanitizer and UndefinedBehaviorSanitizer (scripts/test.sh runs the suite this
# way too). -O1 keeps the suite fast enough; UBSan's alignment, null, pointer-overflow, object-size and vptr
# checks are left out: ASan covers null and object-size, and the pointer checks triple the compile time of
# Eigen's expression templates.
option(DARKHOLE_SANITIZE "Build tests and examples with ASan + UBSan (-O1)" OFF)
if(DARKHOLE_SANITIZE)
  set(DARKHOLE_SANITIZERS -fsanitize=address,undefined -fno-sanitize=alignment,null,pointer-overflow,object-size,vptr
      -fno-sanitize-recover=all)
  add_compile_options(-O1 -fno-omit-frame-pointer ${DARKHOLE_SANITIZERS})
  add_link_options(${DARKHOLE_SANITIZERS})
elseif(DARKHOLE_TOP_LEVEL AND NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

# Our own programs (tests, examples, benchmarks) run where they are built: let the compiler use the machine's
# vector units (AVX2/AVX-512 make Eigen's complex products about 3x faster than the SSE2 baseline).
option(DARKHOLE_NATIVE "Build tests, examples and benchmarks with -march=native" ${DARKHOLE_TOP_LEVEL})
if(DARKHOLE_NATIVE)
  add_compile_options(-march=native)
endif()

# The experiment room's templates compiled once, in two translation units (one per policy, so both cores of a CI
# machine work on them), for this build's own programs: the `darkhole` program, the Python module and the tests link it instead of
# instantiating the experiment each (see include/darkhole/experiment/run.hpp). Not installed: users of the headers
# instantiate what they use, or compile the same four files.
if(DARKHOLE_WITH_IO AND (DARKHOLE_BUILD_EXAMPLES OR DARKHOLE_BUILD_PYTHON OR DARKHOLE_BUILD_TESTS))
  add_library(darkhole_experiment_compiled STATIC src/experiment/lyot.cpp src/experiment/phase_mask.cpp)
  add_library(darkhole::experiment_compiled ALIAS darkhole_experiment_compiled)
  target_link_libraries(darkhole_experiment_compiled PUBLIC darkhole::experiment)
  target_compile_definitions(darkhole_experiment_compiled PUBLIC DARKHOLE_EXPERIMENT_COMPILED)
  # the Python module is a shared object
  set_target_properties(darkhole_experiment_compiled PROPERTIES POSITION_INDEPENDENT_CODE ON)
  target_compile_options(darkhole_experiment_compiled PRIVATE -Wno-maybe-uninitialized)
  # In the suite's sanitized build, one unit for both policies: they share most instantiations (under the sanitizers
  # 287 s of CPU against 206 + 169 s as two units, 2026-12-25), and the other core has the tests' batch to compile
  # meanwhile. The Release build keeps two, so that the main job's first build has the program on both cores.
  if(DARKHOLE_SANITIZE)
    set_target_properties(darkhole_experiment_compiled PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
  endif()
endif()

if(DARKHOLE_BUILD_TESTS)
  enable_testing()
endif()
# The Python module first: its one unity batch is among the longest compilations, and Make starts the directories'
# targets in this order; started last, it compiled alone on one core of two at the end of a fresh build.
if(DARKHOLE_BUILD_PYTHON)
  add_subdirectory(python)
endif()
if(DARKHOLE_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(DARKHOLE_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(DARKHOLE_BUILD_BENCHMARKS)
  add_subdirectory(benchmarks)
endif()
if(DARKHOLE_BUILD_DOCS)
  add_subdirectory(docs)
endif()
