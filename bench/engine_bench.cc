// Throughput of the reward engine's hot path and of training, plus the machine's GEMM rate as
// the FLOP ceiling. Google Benchmark drives the loops; --flat_json=FILE also writes the
// headline figures as a flat JSON object (name -> number) for build/bench-results.json.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <benchmark/benchmark.h>
#include <immintrin.h>

#include <fstream>
#include <map>
#include <random>
#include <string>
#include <thread>

#include "bench/flat_json.h"
#include "common/image.h"
#include "services/reward/dual_rule.h"
#include "services/reward/engine/session.h"
#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

using ar3l::testing::RandomFrames;

// The serving layout: LibTorch at one thread, members spread over this pool (--threads=N).
ComputePool* compute_pool = nullptr;

// FLOPs of one frame through every encoder of both ensembles once (convs + linear layers).
double MflopPerFrame(const ModelConfig& c) {
  double flops = 0;
  int h = c.input_height, w = c.input_width, in = 3;
  const int kernels[] = {5, 3, 3, 3}, strides[] = {3, 2, 2, 2}, outs[] = {16, 32, 64, 128};
  for (int i = 0; i < 4; ++i) {
    h = (h - kernels[i]) / strides[i] + 1;
    w = (w - kernels[i]) / strides[i] + 1;
    flops += 2.0 * outs[i] * h * w * in * kernels[i] * kernels[i];
    in = outs[i];
  }
  const double flat = 128.0 * h * w;
  const double absolute = flops + 2 * flat, relative = flops + 2 * flat * c.embedding_dim;
  return c.ensemble_size * (absolute + relative) / 1e6;
}

ModelConfig ConfigIn(InferencePrecision precision) {
  ModelConfig config;
  config.inference_precision = precision;
  return config;
}

// One env step for a batch of envs: encode x_t once per member, compare with the cached
// embeddings of x_{t-k} in both orders, apply the tau rule and the dual mix.
template <InferencePrecision kPrecision>
void BM_DualReward(benchmark::State& state) {
  const int batch = static_cast<int>(state.range(0));
  if (!InferencePrecisionSupported(kPrecision)) {
    state.SkipWithError("precision not available on this CPU");
    return;
  }
  auto models = RewardModels::Create(ConfigIn(kPrecision));
  const RewardRule rule;
  const auto frames = RandomFrames(batch, (*models)->frame_floats(), 1);
  const auto earlier =
      (*models)->Encode(RandomFrames(batch, (*models)->frame_floats(), 2).data(), batch);
  std::vector<float> dual(batch);
  for (auto _ : state) {
    auto encoded = (*models)->Encode(frames.data(), batch, compute_pool);
    auto compared =
        (*models)->Compare(earlier->embeddings.data(), encoded->embeddings.data(), batch);
    for (int i = 0; i < batch; ++i) {
      const float relative =
          RelativeReward((*compared)[i].forward, (*compared)[i].backward, rule.tau);
      dual[i] = DualReward(encoded->absolute[i], relative, rule.alpha);
    }
    benchmark::DoNotOptimize(dual.data());
  }
  state.SetItemsProcessed(state.iterations() * batch);
  state.counters["mflop_per_frame"] = MflopPerFrame(ModelConfig{});
}
BENCHMARK_TEMPLATE(BM_DualReward, InferencePrecision::kFp32)
    ->Name("BM_DualReward")
    ->Arg(1)
    ->Arg(16)
    ->Arg(32)
    ->Arg(64)
    ->MinTime(3.0)
    ->UseRealTime();
BENCHMARK_TEMPLATE(BM_DualReward, InferencePrecision::kBf16)
    ->Name("BM_DualRewardBf16")
    ->Arg(1)
    ->Arg(16)
    ->Arg(64)
    ->MinTime(3.0)
    ->UseRealTime();

// Where the time of one step goes: the encoders, then the comparison heads.
void BM_EncodeOnly(benchmark::State& state) {
  const int batch = static_cast<int>(state.range(0));
  auto models = RewardModels::Create(ModelConfig{});
  const auto frames = RandomFrames(batch, (*models)->frame_floats(), 1);
  for (auto _ : state) {
    benchmark::DoNotOptimize((*models)->Encode(frames.data(), batch, compute_pool).ok());
  }
  state.SetItemsProcessed(state.iterations() * batch);
}
BENCHMARK(BM_EncodeOnly)->Arg(1)->Arg(16)->Arg(64)->MinTime(1.0)->UseRealTime();

void BM_CompareOnly(benchmark::State& state) {
  const int batch = static_cast<int>(state.range(0));
  auto models = RewardModels::Create(ModelConfig{});
  const auto a = (*models)->Encode(RandomFrames(batch, (*models)->frame_floats(), 1).data(), batch);
  const auto b = (*models)->Encode(RandomFrames(batch, (*models)->frame_floats(), 2).data(), batch);
  for (auto _ : state) {
    benchmark::DoNotOptimize(
        (*models)->Compare(a->embeddings.data(), b->embeddings.data(), batch).ok());
  }
  state.SetItemsProcessed(state.iterations() * batch);
}
BENCHMARK(BM_CompareOnly)->Arg(1)->Arg(16)->Arg(64)->MinTime(1.0)->UseRealTime();

// A session on an in-memory database with the serving compute layout; every env shows the
// same random raw 84x84 frame.
struct BenchSession {
  std::unique_ptr<storage::Database> db;  // declared first: outlives the session
  std::unique_ptr<Session> session;
  std::vector<uint8_t> frame = std::vector<uint8_t>(84 * 84 * 3);

  explicit BenchSession(InferencePrecision precision = InferencePrecision::kFp32) {
    auto opened = storage::Database::Open(":memory:");
    db = std::move(*opened);
    SessionSettings settings;
    settings.goal = "bench";
    settings.model.inference_precision = precision;
    (void)db->sessions().Create({"bench", "bench", settings.ToText()}, 0);
    EngineLimits limits;
    limits.compute_pool = compute_pool;
    auto session_opened = Session::Open("bench", settings, db.get(), limits, nullptr);
    session = std::move(*session_opened);
    std::mt19937 rng(5);
    for (auto& v : frame) v = static_cast<uint8_t>(rng());
  }

  // One step of `env_ids[first, first + count)`.
  std::vector<ObservationView> Step(const std::vector<std::string>& env_ids, size_t first,
                                    size_t count, uint64_t step) const {
    std::vector<ObservationView> batch;
    for (size_t e = first; e < first + count; ++e) {
      batch.push_back({env_ids[e],
                       "ep",
                       step,
                       {ImageEncoding::kRawRgb8, frame.data(), frame.size(), 84, 84},
                       {},
                       {}});
    }
    return batch;
  }
};

std::vector<std::string> EnvIds(int count) {
  std::vector<std::string> ids;
  for (int e = 0; e < count; ++e) ids.push_back("env" + std::to_string(e));
  return ids;
}

// The engine's session path in process (decode, encoders, rings, replay, no network): what
// the service adds on top of BM_DualReward before gRPC.
template <InferencePrecision kPrecision>
void BM_SessionStep(benchmark::State& state) {
  const int envs = static_cast<int>(state.range(0));
  if (!InferencePrecisionSupported(kPrecision)) {
    state.SkipWithError("precision not available on this CPU");
    return;
  }
  const BenchSession bench(kPrecision);
  const std::vector<std::string> env_ids = EnvIds(envs);
  uint64_t step = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(
        bench.session->ComputeRewards(bench.Step(env_ids, 0, envs, step)).size());
    ++step;
  }
  state.SetItemsProcessed(state.iterations() * envs);
}
BENCHMARK_TEMPLATE(BM_SessionStep, InferencePrecision::kFp32)
    ->Name("BM_SessionStep")
    ->Arg(1)
    ->Arg(16)
    ->Arg(64)
    ->MinTime(2.0)
    ->UseRealTime();
BENCHMARK_TEMPLATE(BM_SessionStep, InferencePrecision::kBf16)
    ->Name("BM_SessionStepBf16")
    ->Arg(64)
    ->MinTime(2.0)
    ->UseRealTime();

// The in-process counterpart of the service's 4 streams x 16 envs: 4 threads stepping 16 envs
// each through one session at once (dynamic batching merges their requests).
template <InferencePrecision kPrecision>
void BM_SessionConcurrentCallers(benchmark::State& state) {
  const int callers = static_cast<int>(state.range(0));
  constexpr int kEnvs = 16, kSteps = 20;
  if (!InferencePrecisionSupported(kPrecision)) {
    state.SkipWithError("precision not available on this CPU");
    return;
  }
  const BenchSession bench(kPrecision);
  const std::vector<std::string> env_ids = EnvIds(callers * kEnvs);
  uint64_t first_step = 0;
  for (auto _ : state) {
    std::vector<std::thread> threads;
    for (int c = 0; c < callers; ++c) {
      threads.emplace_back([&, c] {
        for (uint64_t t = first_step; t < first_step + kSteps; ++t) {
          benchmark::DoNotOptimize(
              bench.session->ComputeRewards(bench.Step(env_ids, c * kEnvs, kEnvs, t)).size());
        }
      });
    }
    for (auto& thread : threads) thread.join();
    first_step += kSteps;
  }
  state.SetItemsProcessed(state.iterations() * callers * kEnvs * kSteps);
}
BENCHMARK_TEMPLATE(BM_SessionConcurrentCallers, InferencePrecision::kFp32)
    ->Name("BM_SessionConcurrentCallers")
    ->Arg(4)
    ->MinTime(3.0)
    ->UseRealTime();
BENCHMARK_TEMPLATE(BM_SessionConcurrentCallers, InferencePrecision::kBf16)
    ->Name("BM_SessionConcurrentCallersBf16")
    ->Arg(4)
    ->MinTime(3.0)
    ->UseRealTime();

// Raw 256x256 RGB8 (a typical render) -> 84x84 CHW float, the per-frame input cost.
void BM_PrepareRawFrame(benchmark::State& state) {
  std::vector<uint8_t> raw(256 * 256 * 3, 77);
  std::vector<float> out(3 * 84 * 84);
  const ImageView view{ImageEncoding::kRawRgb8, raw.data(), raw.size(), 256, 256};
  for (auto _ : state) {
    benchmark::DoNotOptimize(PrepareFrame(view, DecodeLimits{}, 84, 84, out.data()).ok());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_PrepareRawFrame)->MinTime(1.0);

void BM_TrainUpdate(benchmark::State& state) {
  ModelConfig config;
  config.batch_size = static_cast<int>(state.range(0));
  auto trainer = PreferenceTrainer::Create(config);
  const int n = (*trainer)->frame_floats();
  const auto frames = RandomFrames(512, n, 3);
  for (int i = 0; i < 256; ++i) {
    (void)(*trainer)->AddPair(&frames[2 * i * n], &frames[(2 * i + 1) * n], i % 2);
  }
  for (auto _ : state) benchmark::DoNotOptimize((*trainer)->Train(1, compute_pool).ok());
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_TrainUpdate)->Arg(32)->MinTime(5.0)->UseRealTime()->Unit(benchmark::kMillisecond);

// The fp32 FMA peak of all cores: on each core a thread runs kChains independent chains of
// 512-bit (else 256-bit) fused multiply-adds, enough in flight to cover the FMA latency of
// every pipe (Zen 4/5 and recent Intel: 2 pipes x 4 cycles = 8; 16 leaves margin). This is
// the real compute limit; OpenBLAS's GEMM rate is below it (the engine beats that).
constexpr int kChains = 16;
constexpr int64_t kFmaRounds = 1 << 22;

__attribute__((target("avx512f"))) double FmaChainsAvx512(float seed) {
  __m512 acc[kChains];
  for (int c = 0; c < kChains; ++c) acc[c] = _mm512_set1_ps(seed + c);
  const __m512 a = _mm512_set1_ps(0.999999f), b = _mm512_set1_ps(1e-7f);
  for (int64_t r = 0; r < kFmaRounds; ++r) {
    for (int c = 0; c < kChains; ++c) acc[c] = _mm512_fmadd_ps(acc[c], a, b);
  }
  // Stored, not _mm512_reduce_add_ps (GCC 12 warns inside its own header for that one).
  alignas(64) float lanes[16];
  float out = 0;
  for (int c = 0; c < kChains; ++c) {
    _mm512_store_ps(lanes, acc[c]);
    for (float v : lanes) out += v;
  }
  benchmark::DoNotOptimize(out);
  return 2.0 * 16 * kChains * kFmaRounds;  // FLOPs
}

__attribute__((target("avx2,fma"))) double FmaChainsAvx2(float seed) {
  __m256 acc[kChains];
  for (int c = 0; c < kChains; ++c) acc[c] = _mm256_set1_ps(seed + c);
  const __m256 a = _mm256_set1_ps(0.999999f), b = _mm256_set1_ps(1e-7f);
  for (int64_t r = 0; r < kFmaRounds; ++r) {
    for (int c = 0; c < kChains; ++c) acc[c] = _mm256_fmadd_ps(acc[c], a, b);
  }
  alignas(32) float lanes[8];
  float out = 0;
  for (int c = 0; c < kChains; ++c) {
    _mm256_store_ps(lanes, acc[c]);
    for (float v : lanes) out += v;
  }
  benchmark::DoNotOptimize(out);
  return 2.0 * 8 * kChains * kFmaRounds;
}

void BM_FmaPeak(benchmark::State& state) {
  const int cores = static_cast<int>(std::thread::hardware_concurrency());
  const bool avx512 = __builtin_cpu_supports("avx512f");
  double flops = 0;
  for (auto _ : state) {
    std::vector<std::thread> threads;
    std::vector<double> done(cores);
    for (int t = 0; t < cores; ++t) {
      threads.emplace_back(
          [&, t] { done[t] = avx512 ? FmaChainsAvx512(1.0f + t) : FmaChainsAvx2(1.0f + t); });
    }
    for (auto& thread : threads) thread.join();
    for (double d : done) flops += d;
  }
  state.counters["gflops"] = benchmark::Counter(flops / 1e9, benchmark::Counter::kIsRate);
  state.counters["vector_bits"] = avx512 ? 512 : 256;
}
BENCHMARK(BM_FmaPeak)->MinTime(2.0)->UseRealTime();

// The machine's matrix-product rate on all cores: the FLOP ceiling the engine is compared to.
void BM_Gemm(benchmark::State& state) {
  const int cores = static_cast<int>(std::thread::hardware_concurrency());
  ConfigureComputeThreads(cores, /*blas_threads=*/cores);
  const int64_t n = state.range(0);
  const at::Tensor a = at::rand({n, n}), b = at::rand({n, n});
  at::Tensor c = at::empty({n, n});
  for (auto _ : state) at::mm_out(c, a, b);
  ConfigureComputeThreads(1);  // back to the serving layout
  state.counters["gflops"] =
      benchmark::Counter(2.0 * n * n * n * state.iterations() / 1e9, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_Gemm)->Arg(1024)->MinTime(2.0)->UseRealTime();

// Collects the headline figures while the console reporter prints everything.
class FlatJsonReporter : public benchmark::ConsoleReporter {
 public:
  std::map<std::string, double> figures;

  void ReportRuns(const std::vector<Run>& runs) override {
    ConsoleReporter::ReportRuns(runs);
    for (const Run& run : runs) {
      const std::string name = run.benchmark_name();
      auto items = run.counters.find("items_per_second");
      const double rate = items == run.counters.end() ? 0 : double(items->second);
      if (name.rfind("BM_DualReward/", 0) == 0) {
        const std::string batch = name.substr(14, name.find('/', 14) - 14);
        figures["engine_frames_per_s_b" + batch] = rate;
      } else if (name.rfind("BM_DualRewardBf16/", 0) == 0) {
        const std::string batch = name.substr(18, name.find('/', 18) - 18);
        figures["engine_frames_per_s_b" + batch + "_bf16"] = rate;
      } else if (name.rfind("BM_SessionStepBf16/", 0) == 0) {
        const std::string batch = name.substr(19, name.find('/', 19) - 19);
        figures["engine_session_frames_per_s_b" + batch + "_bf16"] = rate;
      } else if (name.rfind("BM_SessionConcurrentCallersBf16/4/", 0) == 0) {
        figures["engine_session_frames_per_s_4x16_bf16"] = rate;
      } else if (name.rfind("BM_FmaPeak", 0) == 0) {
        figures["fma_peak_gflops"] = run.counters.at("gflops");

      } else if (name.rfind("BM_SessionStep/", 0) == 0) {
        const std::string batch = name.substr(15, name.find('/', 15) - 15);
        figures["engine_session_frames_per_s_b" + batch] = rate;
      } else if (name.rfind("BM_SessionConcurrentCallers/4/", 0) == 0) {
        figures["engine_session_frames_per_s_4x16"] = rate;
      } else if (name.rfind("BM_TrainUpdate/32", 0) == 0) {
        figures["train_updates_per_s_b32"] = rate;
      } else if (name.rfind("BM_PrepareRawFrame", 0) == 0) {
        figures["prepare_raw256_frames_per_s"] = rate;
      } else if (name.rfind("BM_Gemm/1024", 0) == 0) {
        figures["gemm_gflops"] = run.counters.at("gflops");
      }
    }
  }
};

}  // namespace
}  // namespace ar3l::reward

int main(int argc, char** argv) {
  std::string flat_json;
  int threads = static_cast<int>(std::thread::hardware_concurrency());
  std::vector<char*> args;
  for (int i = 0; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg.rfind("--flat_json=", 0) == 0)
      flat_json = arg.substr(12);
    else if (arg.rfind("--threads=", 0) == 0)
      threads = std::stoi(arg.substr(10));
    else
      args.push_back(argv[i]);
  }
  int count = static_cast<int>(args.size());
  ar3l::reward::ConfigureComputeThreads(1);
  ar3l::reward::ComputePool pool(threads);
  ar3l::reward::compute_pool = &pool;
  benchmark::Initialize(&count, args.data());
  ar3l::reward::FlatJsonReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();

  auto& f = reporter.figures;
  const double mflop = ar3l::reward::MflopPerFrame(ar3l::reward::ModelConfig{});
  if (f.count("engine_frames_per_s_b64") && f.count("gemm_gflops") && f["gemm_gflops"] > 0) {
    f["engine_gflops_b64"] = f["engine_frames_per_s_b64"] * mflop / 1e3;
    f["engine_fraction_of_gemm_peak_b64"] = f["engine_gflops_b64"] / f["gemm_gflops"];
  }
  if (f.count("fma_peak_gflops") && f["fma_peak_gflops"] > 0) {
    for (const std::string suffix : {"", "_bf16"}) {
      if (!f.count("engine_frames_per_s_b64" + suffix)) continue;
      f["engine_gflops_b64" + suffix] = f["engine_frames_per_s_b64" + suffix] * mflop / 1e3;
      f["engine_fraction_of_fma_peak_b64" + suffix] =
          f["engine_gflops_b64" + suffix] / f["fma_peak_gflops"];
    }
  }
  if (f.count("engine_frames_per_s_b64") && f.count("engine_frames_per_s_b64_bf16")) {
    f["engine_bf16_over_fp32_b64"] =
        f["engine_frames_per_s_b64_bf16"] / f["engine_frames_per_s_b64"];
  }
  f["engine_mflop_per_frame"] = mflop;
  ar3l::bench::WriteFlatJson(flat_json, f);
  return 0;
}
