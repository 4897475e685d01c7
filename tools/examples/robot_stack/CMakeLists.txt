# A robot-stack style C++ program around the generated Panda controller.
#   cmake -S tools/examples/robot_stack -B build && cmake --build build && ./build/robot_stack 2000
cmake_minimum_required(VERSION 3.16)
project(tankctl_robot_stack_example LANGUAGES C CXX)

set(TANKCTL_CONTROLLER_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../../generated/panda_paper"
    CACHE PATH "folder written by `tankctl generate` (holds CMakeLists.txt, panda_paper.c/.h)")

# The generated folder is a CMake project with a library target named after the controller.
add_subdirectory(${TANKCTL_CONTROLLER_DIR} panda_paper)

add_executable(robot_stack main.cpp)
set_target_properties(robot_stack PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON)
target_compile_options(robot_stack PRIVATE -Wall -Wextra -O2)
find_package(Threads REQUIRED)
target_link_libraries(robot_stack PRIVATE panda_paper Threads::Threads)
