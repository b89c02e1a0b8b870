find_package(benchmark REQUIRED)

add_executable(darkhole_benchmarks main.cpp propagation.cpp jacobian.cpp pairwise.cpp calibration.cpp two_dms.cpp loop.cpp phase_masks.cpp adjoint.cpp ekf.cpp)
target_link_libraries(darkhole_benchmarks PRIVATE darkhole::darkhole benchmark::benchmark)
