find_package(CLI11 REQUIRED)

add_executable(coronagraph_images coronagraph_images/main.cpp)
target_link_libraries(coronagraph_images PRIVATE darkhole::darkhole darkhole::io CLI11::CLI11)
find_package(nlohmann_json REQUIRED)

add_executable(sphere_dark_hole sphere_dark_hole/main.cpp)
target_link_libraries(sphere_dark_hole PRIVATE darkhole::darkhole darkhole::io CLI11::CLI11 nlohmann_json::nlohmann_json)
