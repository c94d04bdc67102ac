# The documentation cannot drift from the code:
#   docs_api_up_to_date      docs/api.md equals what scripts/gen-api-docs.py makes of the protos
#   docs_configuration_flags every flag of both binaries' --help and every SessionConfig field
#                            is named in docs/configuration.md
#   docs_example_python/cpp  the examples of docs/api.md run against a real reward server
#   docs_k8s_manifests       docker/k8s/validate.py: yamllint, cross-references, config keys,
#                            the proxy's nginx config = render-proxy-config's output for the
#                            StatefulSet's replicas (and `nginx -t` when nginx is installed),
#                            schema (python3-kubernetes), kubectl kustomize; fails, never skips,
#                            when yamllint, python3-kubernetes or kubectl (kubernetes-client) is
#                            missing: all three are in scripts/packages.txt
set(docs_python /usr/bin/python3)
get_target_property(docs_descriptor_set ar3l_proto AR3L_DESCRIPTOR_SET)
set(docs_server $<TARGET_FILE:ar3l-reward-server>)

# `ninja -C build docs_api` rewrites docs/api.md in the source tree.
add_custom_target(docs_api
  COMMAND ${docs_python} ${PROJECT_SOURCE_DIR}/scripts/gen-api-docs.py
          --descriptor-set ${docs_descriptor_set}
  DEPENDS ar3l_proto_descriptor_set
  WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}
  COMMENT "Regenerating docs/api.md"
  VERBATIM)

add_test(NAME docs_api_up_to_date
         COMMAND ${docs_python} ${PROJECT_SOURCE_DIR}/scripts/gen-api-docs.py --check
                 --descriptor-set ${docs_descriptor_set})

add_test(NAME docs_configuration_flags
         COMMAND ${docs_python} ${CMAKE_CURRENT_SOURCE_DIR}/check_configuration_docs.py
                 --doc ${PROJECT_SOURCE_DIR}/docs/configuration.md
                 --descriptor-set ${docs_descriptor_set}
                 --reward-server ${docs_server}
                 --labeler $<TARGET_FILE:ar3l-labeler>)

add_executable(docs_quickstart_cpp ${PROJECT_SOURCE_DIR}/docs/examples/quickstart.cc)
target_link_libraries(docs_quickstart_cpp PRIVATE ar3l_client)

add_test(NAME docs_example_python
         COMMAND ${docs_python} ${CMAKE_CURRENT_SOURCE_DIR}/run_with_server.py
                 --server ${docs_server}
                 --env PYTHONPATH=${AR3L_PYTHON_DIR}:${PROJECT_SOURCE_DIR}/clients/python
                 -- ${docs_python} ${PROJECT_SOURCE_DIR}/docs/examples/quickstart.py {address})
add_test(NAME docs_example_cpp
         COMMAND ${docs_python} ${CMAKE_CURRENT_SOURCE_DIR}/run_with_server.py
                 --server ${docs_server} -- $<TARGET_FILE:docs_quickstart_cpp> {address})

add_test(NAME docs_k8s_manifests
         COMMAND ${docs_python} ${PROJECT_SOURCE_DIR}/docker/k8s/validate.py
                 --reward-server ${docs_server} --labeler $<TARGET_FILE:ar3l-labeler>)
set_tests_properties(docs_api_up_to_date docs_configuration_flags docs_example_python
                     docs_example_cpp docs_k8s_manifests PROPERTIES TIMEOUT 300)
