# The ROS wheels' exported *__rosidl_generator_py targets carry include paths of the machine that
# built the wheels (/opt/python/cpXY-...). Point them at this interpreter's headers instead, or
# CMake rejects the non-existent paths at generate time (docs/PLATFORM.md).
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
get_property(_cityar_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_t IN LISTS _cityar_targets)
  get_target_property(_inc ${_t} INTERFACE_INCLUDE_DIRECTORIES)
  if(_inc AND "${_inc}" MATCHES "/opt/python/cp")
    set_target_properties(${_t} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()
