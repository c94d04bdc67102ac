# The labeler, in three libraries, one folder each, and the ar3l-labeler binary:
#   core/     ar3l_labeler_core: prompts, answer parsing, VLM wire formats over libcurl, backends,
#             retries, rate limits, budget, response cache, the scripted teacher, the Labeler,
#             and the flags all three commands share (no gRPC)
#   serve/    ar3l_labeler_grpc: `serve`: LabelerService, the pull loop over reward servers
#   offline/  ar3l_labeler_commands: `batch` and `eval`: pair datasets, the resumable job,
#             exports, pushes to a reward session, the accuracy report
#   main.cc   the binary: dispatches to the commands of commands.h
find_package(nlohmann_json 3 REQUIRED)

add_subdirectory(core)
add_subdirectory(serve)
add_subdirectory(offline)

add_executable(ar3l-labeler main.cc)
target_link_libraries(ar3l-labeler PRIVATE ar3l_labeler_grpc ar3l_labeler_commands Threads::Threads)
