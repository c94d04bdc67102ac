// ar3l-labeler: asks VLMs (or the scripted teacher) which of two frames is closer to a goal.
//   ar3l-labeler serve  pull queries from reward servers, label them, send the labels back;
//                       serve the LabelerService gRPC API
//   ar3l-labeler batch  label a dataset offline (pairs folder or reward-server database)
//   ar3l-labeler eval   the paper's label-accuracy protocol on a labelled pair dataset
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "services/labeler/commands.h"
#include "services/server_support/mapped_file_fault.h"

namespace {

constexpr char kUsage[] =
    "usage: ar3l-labeler <command> [flags]\n"
    "  serve   pull queries from reward servers and label them; serve LabelerService\n"
    "  batch   label a dataset offline into SQLite; export JSONL/CSV; push to a session\n"
    "  eval    label-accuracy evaluation (paper Table 1) on a labelled pair dataset\n"
    "'ar3l-labeler <command> --help' lists the command's flags.\n";

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2 || std::strcmp(argv[1], "--help") == 0 || std::strcmp(argv[1], "-h") == 0 ||
      std::strcmp(argv[1], "help") == 0) {
    std::fputs(kUsage, argc < 2 ? stderr : stdout);
    return argc < 2 ? 2 : 0;
  }
  const std::string command = argv[1];
  const std::vector<std::string> args(argv + 2, argv + argc);
  ar3l::ExitCleanlyOnMappedFileFault("labeler");
  if (command == "serve") return ar3l::labeler::RunServe(args);
  if (command == "batch") return ar3l::labeler::RunBatch(args);
  if (command == "eval") return ar3l::labeler::RunEval(args);
  std::fprintf(stderr, "ar3l-labeler: unknown command \"%s\"\n%s", command.c_str(), kUsage);
  return 2;
}
