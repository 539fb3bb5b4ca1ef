# Injected by scripts/build_msgs.sh (CMAKE_PROJECT_INCLUDE); not used by colcon on a ROS install.
#
# The ros-jazzy-* PyPI wheels were built in a manylinux container, and their exported
# <pkg>__rosidl_generator_py targets carry that container's paths in
# INTERFACE_INCLUDE_DIRECTORIES:
#   /opt/python/cp311-cp311/include/python3.11
#   /opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include
# CMake's generate step rejects imported targets with non-existent include paths. At the
# end of the top-level CMakeLists.txt, rewrite such paths to this venv's Python and numpy
# include folders (only paths that do not exist are touched).
cmake_minimum_required(VERSION 3.21)  # DEFER (3.19), IMPORTED_TARGETS (3.21)

function(_agv_fix_wheel_python_paths)
  if(NOT Python3_EXECUTABLE)
    return()
  endif()
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" -c
      "import sysconfig, numpy; print(sysconfig.get_paths()['include']); print(numpy.get_include())"
    OUTPUT_VARIABLE _out OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _rc)
  if(NOT _rc EQUAL 0)
    message(WARNING "ros_wheels_fixups: could not ask ${Python3_EXECUTABLE} for include dirs")
    return()
  endif()
  string(REPLACE "\n" ";" _out "${_out}")
  list(GET _out 0 _py_inc)
  list(GET _out 1 _np_inc)
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  set(_fixed 0)
  foreach(_t IN LISTS _targets)
    get_target_property(_type ${_t} TYPE)
    if(_type STREQUAL "INTERFACE_LIBRARY" AND CMAKE_VERSION VERSION_LESS 3.19)
      continue()
    endif()
    get_target_property(_dirs ${_t} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_new "")
    set(_changed FALSE)
    foreach(_d IN LISTS _dirs)
      if(NOT _d MATCHES "^\\$<" AND NOT EXISTS "${_d}")
        if(_d MATCHES "/numpy/(_core|core)/include$")
          set(_d "${_np_inc}")
          set(_changed TRUE)
        elseif(_d MATCHES "/include/python3\\.[0-9]+$")
          set(_d "${_py_inc}")
          set(_changed TRUE)
        endif()
      endif()
      list(APPEND _new "${_d}")
    endforeach()
    if(_changed)
      list(REMOVE_DUPLICATES _new)
      set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new}")
      math(EXPR _fixed "${_fixed} + 1")
    endif()
  endforeach()
  message(STATUS "ros_wheels_fixups: rewrote Python/numpy include dirs of ${_fixed} imported targets")
endfunction()

if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _agv_fix_wheel_python_paths)
endif()
