find_package(CLI11 REQUIRED)

add_executable(coronagraph_images coronagraph_images/main.cpp)
target_link_libraries(coronagraph_images PRIVATE darkhole::darkhole darkhole::io CLI11::CLI11)
