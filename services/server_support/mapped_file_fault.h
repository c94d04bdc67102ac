// A clean exit instead of a SIGBUS when a memory-mapped file stops being writable underneath
// the process. SQLite keeps its WAL index in "<database>-shm", mapped shared; when the file
// system turns read-only or the files are made immutable, the next touch of that mapping is
// a SIGBUS inside SQLite (measured: the first statement after `chattr +i` on the database's
// files), which no error path can catch. The handler names the file in one JSON log line and
// exits with kMappedFileFaultExitCode; the restart then fails to open the database with an
// ordinary error until the file system is writable again. A SIGBUS outside a file mapping
// (a real bug) keeps its default action and core dump.
#pragma once

namespace ar3l {

// sysexits.h's EX_IOERR.
inline constexpr int kMappedFileFaultExitCode = 74;

// Installs the SIGBUS handler for the process; `component` (a string literal, kept) names
// the program in the log line, as LogEvent's component does.
void ExitCleanlyOnMappedFileFault(const char* component);

}  // namespace ar3l
