cmake_minimum_required(VERSION 3.16)
project(spanmorph_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ValveCommand.msg"
  "msg/RawSample.msg"
  "msg/WingTarget.msg"
  "msg/PidState.msg"
  "msg/SpanCommand.msg"
  DEPENDENCIES std_msgs
)

# The ROS 2 wheels on PyPI export CMake targets whose include paths point at their build host
# (/opt/python/cp311-cp311/...). Rewrite those to this machine's Python and NumPy headers.
# On a real ROS install no such path exists and this block changes nothing.
find_package(Python3 COMPONENTS Interpreter Development NumPy QUIET)
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_dirs AND "${_dirs}" MATCHES "^/opt/python/|;/opt/python/")
    set(_fixed "")
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "^/opt/python/.*numpy")
        list(APPEND _fixed ${Python3_NumPy_INCLUDE_DIRS})
      elseif(_dir MATCHES "^/opt/python/")
        list(APPEND _fixed ${Python3_INCLUDE_DIRS})
      else()
        list(APPEND _fixed ${_dir})
      endif()
    endforeach()
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
