find_package(doctest REQUIRED)
include(doctest)

# The suites compile as an object library: linked to interface targets only, they start compiling at once instead of
# waiting for the compiled experiment and file_bench_simulator that the executable links and runs (on a fresh 2-core
# build the suite's biggest batch was otherwise the last thing compiled, on one core).
add_library(darkhole_test_objects OBJECT
  main.cpp
  core/test_grid.cpp
  core/test_mft.cpp
  core/test_bad_input.cpp
  core/test_symmetric_eigen.cpp
  masks/test_masks.cpp
  dm/test_deformable_mirror.cpp
  optics/test_psf.cpp
  optics/test_coronagraph.cpp
  optics/test_aberrations.cpp
  optics/test_threads.cpp
  optics/test_registration.cpp
  optics/test_band.cpp
  optics/test_fresnel.cpp
  optics/test_phase_masks.cpp
  optics/test_patch_imaging.cpp
  io/test_files.cpp
  control/test_jacobian.cpp
  control/test_efc.cpp
  control/test_adjoint_efc.cpp
  control/test_band_control.cpp
  control/test_two_dms.cpp
  estimation/test_pairwise.cpp
  estimation/test_model_calibration.cpp
  estimation/test_ekf.cpp
  sim/test_simulated_instrument.cpp
  sim/test_ao_residuals.cpp
  instrument/test_instrument.cpp
  metrics/test_contrast.cpp
  loop/test_dark_hole_loop.cpp
  loop/test_maintenance.cpp
  experiment/test_experiment.cpp)
# the experiment room's own instantiations come compiled (src/experiment/): the tests instantiate only what they add
target_link_libraries(darkhole_test_objects PUBLIC darkhole::experiment doctest::doctest)
target_compile_definitions(darkhole_test_objects PUBLIC DARKHOLE_EXPERIMENT_COMPILED)
# One unity batch: the suites instantiate the same Eigen and darkhole templates, which a batch compiles once. Under
# the sanitizers one batch took 357 s of CPU against 155 + 323 s for two of 16 files (2026-12-25, 7.4 GB at most);
# the other core has the compiled experiment, the Python module and the examples to build meanwhile.
set_target_properties(darkhole_test_objects PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
target_include_directories(darkhole_test_objects PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
# -Wno-maybe-uninitialized: GCC 12 warns falsely inside its own AVX-512 intrinsics as Eigen uses them.
target_compile_options(darkhole_test_objects PRIVATE -Wall -Wextra -Wpedantic -Wno-maybe-uninitialized)
add_executable(darkhole_tests)
target_link_libraries(darkhole_tests PRIVATE darkhole_test_objects darkhole::experiment_compiled)
# The file-exchange test runs a loop against examples/file_bench_simulator in another process.
if(DARKHOLE_BUILD_EXAMPLES)
  add_dependencies(darkhole_tests file_bench_simulator)
  target_compile_definitions(darkhole_test_objects PRIVATE DARKHOLE_FILE_BENCH_SIMULATOR="${PROJECT_BINARY_DIR}/examples/file_bench_simulator")
  target_include_directories(darkhole_test_objects PRIVATE ${PROJECT_SOURCE_DIR}/examples/file_bench_simulator)
endif()
doctest_discover_tests(darkhole_tests)

# The library embeds in another project: once installed (find_package), once as a subdirectory (a separate
# project with its own flags, also in the sanitizer build).
add_test(NAME consumer_find_package
  COMMAND ${CMAKE_COMMAND} -DMODE=find_package -DSOURCE_DIR=${PROJECT_SOURCE_DIR}
          -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer_find_package -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.cmake)
add_test(NAME consumer_add_subdirectory
  COMMAND ${CMAKE_COMMAND} -DMODE=add_subdirectory -DSOURCE_DIR=${PROJECT_SOURCE_DIR}
          -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer_add_subdirectory -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.cmake)

# Every doctest::Approx states its scale (relative unless an absolute part is meant): the lint that finds the next one.
add_test(NAME tests_approx_scale COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -P ${CMAKE_CURRENT_SOURCE_DIR}/lint/approx_scale.cmake)
