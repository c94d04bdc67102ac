// The request types of proto_requests' input format (a method byte, a varint length, the
// message bytes), shared by the target and the seed writer so the two cannot drift apart.
#pragma once

#include <cstdint>

enum Method : uint8_t {
  kCreateSession,
  kGetSession,
  kListSessions,
  kDeleteSession,
  kComputeRewards,
  kStreamRewards,
  kLeaseQueries,
  kIngestLabels,
  kFailQueries,
  kGetModelInfo,
  kTrain,
  kExportCheckpoint,
  kImportCheckpoint,
  kRelabelRewards,
  kGetStats,
  kLabelPair,
  kGetLabelerStats,
  kMethods
};
