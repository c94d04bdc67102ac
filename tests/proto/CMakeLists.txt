# The generated ar3l.v1 code: message round trips, `optional` presence, the service shapes, and
# that every element of the contract carries a doc comment (docs/api.md is built from them).
ar3l_add_test(proto_tests SOURCES proto_test.cc LIBS ar3l_proto)
add_dependencies(proto_tests ar3l_proto_descriptor_set)
target_compile_definitions(proto_tests PRIVATE
  AR3L_PROTO_DESCRIPTOR_SET="$<TARGET_PROPERTY:ar3l_proto,AR3L_DESCRIPTOR_SET>")
