# The wire contract (ar3l.v1): C++ and Python code generated from proto/ar3l/v1/*.proto.
#
# Targets:
#   ar3l_proto            static library of the generated C++ messages and gRPC stubs; PUBLIC
#                         include dir is the generated tree, so consumers write
#                         #include "ar3l/v1/reward_service.grpc.pb.h"; PUBLIC-links protobuf
#                         and grpc++.
#   ar3l_grpc_reflection  interface target for servers that also serve gRPC server reflection
#                         (call grpc::reflection::InitProtoReflectionServerBuilderPlugin()).
#   ar3l_health_proto     static library of the standard grpc.health.v1 messages and stubs
#                         (proto/grpc/health/v1/health.proto), for clients of the health
#                         service: #include "grpc/health/v1/health.grpc.pb.h". Separate from
#                         ar3l_proto because servers get the health service from grpc++ itself.
#   ar3l_proto_python     (ALL) Python modules in ${CMAKE_BINARY_DIR}/python/ar3l_pb/v1/,
#                         imported as `from ar3l_pb.v1 import reward_service_pb2`, and the
#                         grpc.health.v1 ones in .../ar3l_pb/grpc_health/v1/ (`from
#                         ar3l_pb.grpc_health.v1 import health_pb2, health_pb2_grpc`), which
#                         the Python client's health_check uses.
#   ar3l_proto_descriptor_set
#                         ${CMAKE_CURRENT_BINARY_DIR}/ar3l_v1.desc: a FileDescriptorSet with
#                         source info (the doc comments), for docs/api.md and the proto test.
# Everything comes from Debian: protobuf-compiler, protobuf-compiler-grpc, libgrpc++-dev.

find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_program(AR3L_PROTOC protoc REQUIRED)
find_program(AR3L_GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)
find_program(AR3L_GRPC_PYTHON_PLUGIN grpc_python_plugin REQUIRED)

# Generated code only compiles against the libprotobuf headers of the same protoc release.
execute_process(COMMAND "${AR3L_PROTOC}" --version OUTPUT_VARIABLE ar3l_protoc_version
                OUTPUT_STRIP_TRAILING_WHITESPACE)
string(REGEX REPLACE "^libprotoc " "" ar3l_protoc_version "${ar3l_protoc_version}")
if(NOT ar3l_protoc_version VERSION_EQUAL Protobuf_VERSION)
  message(FATAL_ERROR "${AR3L_PROTOC} is version ${ar3l_protoc_version} but the protobuf "
                      "library is ${Protobuf_VERSION}; put Debian's /usr/bin/protoc first")
endif()

set(AR3L_PROTO_ROOT "${CMAKE_CURRENT_SOURCE_DIR}")
set(AR3L_PROTO_FILES ar3l/v1/common.proto ar3l/v1/reward_service.proto
                     ar3l/v1/labeler_service.proto)
set(AR3L_PROTO_SERVICE_FILES ar3l/v1/reward_service.proto ar3l/v1/labeler_service.proto)

set(proto_sources "")
foreach(file IN LISTS AR3L_PROTO_FILES)
  list(APPEND proto_sources "${AR3L_PROTO_ROOT}/${file}")
endforeach()

# ---- C++ -------------------------------------------------------------------------------------
set(gen_dir "${CMAKE_CURRENT_BINARY_DIR}/gen")
set(cpp_outputs "")
foreach(file IN LISTS AR3L_PROTO_FILES)
  string(REGEX REPLACE "\\.proto$" "" stem "${file}")
  list(APPEND cpp_outputs "${gen_dir}/${stem}.pb.h" "${gen_dir}/${stem}.pb.cc")
endforeach()
foreach(file IN LISTS AR3L_PROTO_SERVICE_FILES)
  string(REGEX REPLACE "\\.proto$" "" stem "${file}")
  list(APPEND cpp_outputs "${gen_dir}/${stem}.grpc.pb.h" "${gen_dir}/${stem}.grpc.pb.cc")
endforeach()

add_custom_command(
  OUTPUT ${cpp_outputs}
  COMMAND "${CMAKE_COMMAND}" -E make_directory "${gen_dir}"
  COMMAND "${AR3L_PROTOC}" "--proto_path=${AR3L_PROTO_ROOT}" "--cpp_out=${gen_dir}"
          ${AR3L_PROTO_FILES}
  COMMAND "${AR3L_PROTOC}" "--proto_path=${AR3L_PROTO_ROOT}" "--grpc_out=${gen_dir}"
          "--plugin=protoc-gen-grpc=${AR3L_GRPC_CPP_PLUGIN}" ${AR3L_PROTO_SERVICE_FILES}
  WORKING_DIRECTORY "${AR3L_PROTO_ROOT}"
  DEPENDS ${proto_sources} "${AR3L_PROTOC}" "${AR3L_GRPC_CPP_PLUGIN}"
  COMMENT "Generating C++ code of ar3l.v1"
  VERBATIM)

add_library(ar3l_proto STATIC ${cpp_outputs})
# SYSTEM: warnings inside generated headers are not ours to fix, in this target or its users.
target_include_directories(ar3l_proto SYSTEM PUBLIC "${gen_dir}")
target_link_libraries(ar3l_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
set_target_properties(ar3l_proto PROPERTIES POSITION_INDEPENDENT_CODE ON)

add_library(ar3l_grpc_reflection INTERFACE)
target_link_libraries(ar3l_grpc_reflection INTERFACE ar3l_proto gRPC::grpc++_reflection)

# ---- grpc.health.v1 (clients only) ----------------------------------------------------------
set(health_gen_dir "${CMAKE_CURRENT_BINARY_DIR}/gen_health")
set(health_proto_file grpc/health/v1/health.proto)
set(health_outputs "${health_gen_dir}/grpc/health/v1/health.pb.h"
                   "${health_gen_dir}/grpc/health/v1/health.pb.cc"
                   "${health_gen_dir}/grpc/health/v1/health.grpc.pb.h"
                   "${health_gen_dir}/grpc/health/v1/health.grpc.pb.cc")
add_custom_command(
  OUTPUT ${health_outputs}
  COMMAND "${CMAKE_COMMAND}" -E make_directory "${health_gen_dir}"
  COMMAND "${AR3L_PROTOC}" "--proto_path=${AR3L_PROTO_ROOT}" "--cpp_out=${health_gen_dir}"
          ${health_proto_file}
  COMMAND "${AR3L_PROTOC}" "--proto_path=${AR3L_PROTO_ROOT}" "--grpc_out=${health_gen_dir}"
          "--plugin=protoc-gen-grpc=${AR3L_GRPC_CPP_PLUGIN}" ${health_proto_file}
  WORKING_DIRECTORY "${AR3L_PROTO_ROOT}"
  DEPENDS "${AR3L_PROTO_ROOT}/${health_proto_file}" "${AR3L_PROTOC}" "${AR3L_GRPC_CPP_PLUGIN}"
  COMMENT "Generating C++ code of grpc.health.v1"
  VERBATIM)

add_library(ar3l_health_proto STATIC ${health_outputs})
target_include_directories(ar3l_health_proto SYSTEM PUBLIC "${health_gen_dir}")
target_link_libraries(ar3l_health_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
set_target_properties(ar3l_health_proto PROPERTIES POSITION_INDEPENDENT_CODE ON)

# ---- descriptor set with the doc comments ----------------------------------------------------
set(descriptor_set "${CMAKE_CURRENT_BINARY_DIR}/ar3l_v1.desc")
add_custom_command(
  OUTPUT "${descriptor_set}"
  COMMAND "${AR3L_PROTOC}" "--proto_path=${AR3L_PROTO_ROOT}" --include_source_info
          --include_imports "--descriptor_set_out=${descriptor_set}" ${AR3L_PROTO_FILES}
  WORKING_DIRECTORY "${AR3L_PROTO_ROOT}"
  DEPENDS ${proto_sources} "${AR3L_PROTOC}"
  COMMENT "Generating the ar3l.v1 descriptor set"
  VERBATIM)
add_custom_target(ar3l_proto_descriptor_set ALL DEPENDS "${descriptor_set}")
set_target_properties(ar3l_proto PROPERTIES AR3L_DESCRIPTOR_SET "${descriptor_set}")

# ---- Python ----------------------------------------------------------------------------------
# protoc names Python modules after the .proto paths (ar3l.v1.*), which would clash with the
# Python client package `ar3l`; the stubs are therefore rewritten into the package `ar3l_pb`.
set(py_raw_dir "${CMAKE_CURRENT_BINARY_DIR}/python_raw")
set(AR3L_PYTHON_DIR "${CMAKE_BINARY_DIR}/python" CACHE INTERNAL
    "Directory to put on PYTHONPATH for the generated ar3l_pb package")
set(py_out_dir "${AR3L_PYTHON_DIR}/ar3l_pb/v1")
set(py_outputs "${AR3L_PYTHON_DIR}/ar3l_pb/__init__.py" "${AR3L_PYTHON_DIR}/ar3l_pb/py.typed"
               "${py_out_dir}/__init__.py")
set(py_modules "")
foreach(file IN LISTS AR3L_PROTO_FILES)
  get_filename_component(name "${file}" NAME_WE)
  list(APPEND py_modules "${name}_pb2.py" "${name}_pb2.pyi")
endforeach()
foreach(file IN LISTS AR3L_PROTO_SERVICE_FILES)
  get_filename_component(name "${file}" NAME_WE)
  list(APPEND py_modules "${name}_pb2_grpc.py")
endforeach()
foreach(module IN LISTS py_modules)
  list(APPEND py_outputs "${py_out_dir}/${module}")
endforeach()
# grpc.health.v1 (for the client's health_check), as the subpackage ar3l_pb.grpc_health.v1.
set(py_health_dir "${AR3L_PYTHON_DIR}/ar3l_pb/grpc_health")
set(py_health_modules health_pb2.py health_pb2.pyi health_pb2_grpc.py)
list(APPEND py_outputs "${py_health_dir}/__init__.py" "${py_health_dir}/v1/__init__.py")
foreach(module IN LISTS py_health_modules)
  list(APPEND py_outputs "${py_health_dir}/v1/${module}")
endforeach()

add_custom_command(
  OUTPUT ${py_outputs}
  COMMAND "${CMAKE_COMMAND}" -E rm -rf "${py_raw_dir}"
  COMMAND "${CMAKE_COMMAND}" -E make_directory "${py_raw_dir}"
  COMMAND "${AR3L_PROTOC}" "--proto_path=${AR3L_PROTO_ROOT}" "--python_out=${py_raw_dir}"
          "--pyi_out=${py_raw_dir}" ${AR3L_PROTO_FILES} ${health_proto_file}
  COMMAND "${AR3L_PROTOC}" "--proto_path=${AR3L_PROTO_ROOT}" "--grpc_python_out=${py_raw_dir}"
          "--plugin=protoc-gen-grpc_python=${AR3L_GRPC_PYTHON_PLUGIN}"
          ${AR3L_PROTO_SERVICE_FILES} ${health_proto_file}
  COMMAND "${CMAKE_COMMAND}" "-DIN_DIR=${py_raw_dir}/ar3l/v1" "-DOUT_DIR=${AR3L_PYTHON_DIR}"
          "-DMODULES=${py_modules}" -P "${CMAKE_CURRENT_SOURCE_DIR}/cmake/python_package.cmake"
  COMMAND "${CMAKE_COMMAND}" "-DIN_DIR=${py_raw_dir}/grpc/health/v1" "-DOUT_DIR=${AR3L_PYTHON_DIR}"
          "-DMODULES=${py_health_modules}" -DPROTO_PACKAGE=grpc.health.v1
          -DSUBPACKAGE=grpc_health.v1 -P "${CMAKE_CURRENT_SOURCE_DIR}/cmake/python_package.cmake"
  WORKING_DIRECTORY "${AR3L_PROTO_ROOT}"
  DEPENDS ${proto_sources} "${AR3L_PROTO_ROOT}/${health_proto_file}" "${AR3L_PROTOC}"
          "${AR3L_GRPC_PYTHON_PLUGIN}" "${CMAKE_CURRENT_SOURCE_DIR}/cmake/python_package.cmake"
  COMMENT "Generating Python stubs of ar3l.v1 and grpc.health.v1 (package ar3l_pb)"
  VERBATIM)
add_custom_target(ar3l_proto_python ALL DEPENDS ${py_outputs})
