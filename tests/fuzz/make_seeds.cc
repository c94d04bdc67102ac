// Writes the checked-in seeds of tests/fuzz/corpus/<target>/ (`make fuzz-seeds`): real
// replies of the three VLM APIs, answers, frames encoded by EncodeRgb and OpenCV, config texts
// from ToText, envelopes from WrapCheckpoint, request messages of every RPC, HTTP heads and
// responses; plus, per fixed defect, the input that made it crash, written compactly with
// fuzz::Expand's repetition directive (0xFE hi lo unit 0xFF). Usage: fuzz_make_seeds DIR.
#include <sys/stat.h>
#include <zlib.h>

#include <cstdio>
#include <fstream>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "ar3l/v1/labeler_service.pb.h"
#include "ar3l/v1/reward_service.pb.h"
#include "common/image.h"
#include "services/reward/checkpoint_envelope.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/model_config.h"
#include "tests/fuzz/proto_methods.h"

using namespace ar3l;

namespace {

std::string root;

void Write(const std::string& target, const std::string& name, const std::string& bytes) {
  const std::string dir = root + "/" + target;
  ::mkdir(dir.c_str(), 0755);
  std::ofstream(dir + "/" + name, std::ios::binary) << bytes;
}

// fuzz::Expand's directive: unit repeated count times.
std::string Repeat(const std::string& unit, unsigned count) {
  return std::string("\xFE") + static_cast<char>(count >> 8) + static_cast<char>(count & 0xff) +
         unit + "\xFF";
}

std::string Le16(unsigned v) { return {static_cast<char>(v & 0xff), static_cast<char>(v >> 8)}; }

cv::Mat Gradient(int width, int height) {
  cv::Mat rgb(height, width, CV_8UC3);
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      rgb.at<cv::Vec3b>(y, x) = cv::Vec3b(uint8_t(x * 255 / width), uint8_t(y * 255 / height), 128);
    }
  }
  return rgb;
}

std::string Encoded(const cv::Mat& rgb, ImageEncoding encoding) {
  return EncodeRgb(rgb, encoding, 80).value();
}

std::string Imencode(const cv::Mat& image, const char* ext, std::vector<int> params = {}) {
  std::vector<uchar> out;
  cv::imencode(ext, image, out, params);
  return std::string(out.begin(), out.end());
}

std::string Gzip(const std::string& data) {
  z_stream z{};
  deflateInit2(&z, 9, Z_DEFLATED, 15 + 16, 9, Z_DEFAULT_STRATEGY);
  std::string out(deflateBound(&z, data.size()) + 32, '\0');
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data.data()));
  z.avail_in = static_cast<uInt>(data.size());
  z.next_out = reinterpret_cast<Bytef*>(out.data());
  z.avail_out = static_cast<uInt>(out.size());
  deflate(&z, Z_FINISH);
  out.resize(z.total_out);
  deflateEnd(&z);
  return out;
}

// ---- VLM replies (shapes as ../shared/reference/vlm-http-apis.md documents them) ----------

const char kGeminiOk[] =
    R"({"candidates":[{"content":{"parts":[{"text":"2"}],"role":"model"},"finishReason":"STOP",)"
    R"("index":0}],"usageMetadata":{"promptTokenCount":1290,"candidatesTokenCount":1,)"
    R"("totalTokenCount":1291},"modelVersion":"gemini-2.0-flash"})";
const char kGeminiThinking[] =
    R"({"candidates":[{"content":{"parts":[{"text":"Comparing the arm positions...","thought":true},)"
    R"({"text":"Image 2 is closer.\n\n**2**"}],"role":"model"},"finishReason":"STOP"}],)"
    R"("usageMetadata":{"promptTokenCount":1290,"candidatesTokenCount":12,"thoughtsTokenCount":310}})";
const char kGeminiBlocked[] =
    R"({"promptFeedback":{"blockReason":"SAFETY","safetyRatings":[]},"usageMetadata":{"promptTokenCount":9}})";
const char kGeminiSafety[] = R"({"candidates":[{"finishReason":"SAFETY","index":0}]})";
const char kGemini429[] =
    R"({"error":{"code":429,"message":"You exceeded your current quota, please check your plan and )"
    R"(billing details.","status":"RESOURCE_EXHAUSTED","details":[{"@type":)"
    R"("type.googleapis.com/google.rpc.QuotaFailure","violations":[{"quotaMetric":)"
    R"("generativelanguage.googleapis.com/generate_content_free_tier_requests","quotaId":)"
    R"("GenerateRequestsPerDayPerProjectPerModel-FreeTier"}]},{"@type":)"
    R"("type.googleapis.com/google.rpc.RetryInfo","retryDelay":"45.8s"}]}})";
const char kGemini400Key[] =
    R"({"error":{"code":400,"message":"API key not valid. Please pass a valid API key. )"
    R"(AIzaSyD-9tSrke72PouQMnMX-a7eZSW0jkFMBWY","status":"INVALID_ARGUMENT"}})";
const char kOpenAiOk[] =
    R"({"id":"chatcmpl-B9MBs8CjcvOU2jLn4n570S5qMJKcT","object":"chat.completion","created":)"
    R"(1741569952,"model":"gpt-4o-2024-08-06","choices":[{"index":0,"message":{"role":"assistant",)"
    R"("content":"Image 1 is better.\n\n1","refusal":null},"logprobs":null,"finish_reason":"stop"}],)"
    R"("usage":{"prompt_tokens":1117,"completion_tokens":9,"total_tokens":1126}})";
const char kOpenAiRefusal[] =
    R"({"choices":[{"index":0,"message":{"role":"assistant","content":null,"refusal":)"
    R"("I'm sorry, I can't help with that."},"finish_reason":"stop"}]})";
const char kOpenAiParts[] =
    R"({"choices":[{"message":{"content":[{"type":"text","text":"2"}]},"finish_reason":"length"}]})";
const char kOpenAi429[] =
    R"({"error":{"message":"You exceeded your current quota, please check your plan and billing )"
    R"(details.","type":"insufficient_quota","param":null,"code":"insufficient_quota"}})";
const char kOpenAi401[] =
    R"({"error":{"message":"Incorrect API key provided: sk-proj-********************************)"
    R"(Xk9a. You can find your API key at https://platform.openai.com/account/api-keys.",)"
    R"("type":"invalid_request_error","param":null,"code":"invalid_api_key"}})";
const char kAnthropicOk[] =
    R"({"id":"msg_01XFDUDYJgAACzvnptvVoYEL","type":"message","role":"assistant","model":)"
    R"("claude-3-5-sonnet-20241022","content":[{"type":"text","text":"Final answer: 2"}],)"
    R"("stop_reason":"end_turn","stop_sequence":null,"usage":{"input_tokens":1544,)"
    R"("cache_creation_input_tokens":0,"cache_read_input_tokens":0,"output_tokens":6}})";
const char kAnthropicRefusal[] =
    R"({"type":"message","content":[],"stop_reason":"refusal","usage":{"input_tokens":10,"output_tokens":0}})";
const char kAnthropic529[] =
    R"({"type":"error","error":{"type":"overloaded_error","message":"Overloaded"}})";
const char kAnthropicBilling[] =
    R"({"type":"error","error":{"type":"invalid_request_error","message":"Your credit balance is )"
    R"(too low to access the Anthropic API. Please go to Plans & Billing to upgrade or purchase credits."}})";

void VlmReplies() {
  const std::string t = "vlm_reply";
  Write(t, "gemini_ok", std::string("gemini 200\ncontent-type: application/json\n\n") + kGeminiOk);
  Write(t, "gemini_thinking", std::string("gemini 200\n\n") + kGeminiThinking);
  Write(t, "gemini_blocked", std::string("gemini 200\n\n") + kGeminiBlocked);
  Write(t, "gemini_safety", std::string("gemini 200\n\n") + kGeminiSafety);
  Write(t, "gemini_429_quota", std::string("gemini 429\n\n") + kGemini429);
  Write(t, "gemini_400_key", std::string("gemini 400\n\n") + kGemini400Key);
  Write(t, "openai_ok", std::string("openai 200\n\n") + kOpenAiOk);
  Write(t, "openai_refusal", std::string("openai 200\n\n") + kOpenAiRefusal);
  Write(t, "openai_parts", std::string("openai 200\n\n") + kOpenAiParts);
  Write(t, "openai_429",
        std::string("openai 429\nretry-after-ms: 1500\nretry-after: "
                    "2\nx-ratelimit-remaining-requests: 0\n\n") +
            kOpenAi429);
  Write(t, "openai_401", std::string("openai 401\n\n") + kOpenAi401);
  Write(t, "openai_error_text", "openai 503\n\n{\"error\":\"model is loading\"}");
  Write(t, "openai_not_json", "openai 200\n\n<html><body>Bad gateway</body></html>");
  Write(t, "anthropic_ok", std::string("anthropic 200\n\n") + kAnthropicOk);
  Write(t, "anthropic_refusal", std::string("anthropic 200\n\n") + kAnthropicRefusal);
  Write(
      t, "anthropic_529",
      std::string("anthropic 529\nretry-after: Wed, 21 Oct 2015 07:28:00 GMT\n\n") + kAnthropic529);
  Write(t, "anthropic_billing", std::string("anthropic 400\n\n") + kAnthropicBilling);
  // The fixed defects, as they crashed or misbehaved:
  // retry hints of 1e300 (seconds or ms) converted to INT64_MIN ms: an immediate retry.
  Write(t, "regression_gemini_retry_1e300",
        R"(gemini 429

{"error":{"code":429,"message":"quota","status":"RESOURCE_EXHAUSTED","details":[{"@type":"type.googleapis.com/google.rpc.RetryInfo","retryDelay":"1e300s"}]}})");
  Write(t, "regression_openai_retry_headers_1e300",
        std::string("openai 429\nretry-after-ms: 1e300\nretry-after: 1e300\n\n") + kOpenAi429);
  Write(t, "regression_anthropic_retry_after_1e300",
        std::string("anthropic 529\nretry-after: 1e300\n\n") + kAnthropic529);
  // A 40,000-character key-like message: std::regex in RedactSecrets overflowed the stack.
  Write(t, "regression_redact_40k_key",
        "openai 401\n\n{\"error\":{\"message\":\"Incorrect API key provided: sk-" +
            Repeat("a", 40000) + "\",\"code\":\"invalid_api_key\"}}");
  Write(t, "regression_redact_40k_aiza",
        "gemini 400\n\n{\"error\":{\"message\":\"API key not valid: AIza" + Repeat("Xy", 20000) +
            "\",\"status\":\"INVALID_ARGUMENT\"}}");
  // Near misses: 4,000 key characters, JSON 64 levels deep (the limit) and 5,000 (refused).
  Write(t, "redact_4k_key",
        "openai 401\n\n{\"error\":{\"message\":\"Incorrect API key provided: sk-" +
            Repeat("b", 4000) + "\",\"code\":\"invalid_api_key\"}}");
  Write(t, "json_64_levels", "openai 200\n\n" + Repeat("[", 64) + Repeat("]", 64));
  Write(t, "json_5000_levels_error",
        "anthropic 500\n\n{\"error\":" + Repeat("[", 5000) + Repeat("]", 5000) + "}");
  // JSON a million levels deep (a 2 MB body), and deep where the parsers took sub-objects:
  // copying the parsed value recursed once per level and overflowed the stack.
  const std::string open16(16, '['), close16(16, ']');
  Write(t, "regression_json_1m_levels",
        "openai 200\n\n" + Repeat(open16, 65535) + Repeat(close16, 65535));
  Write(t, "regression_json_deep_error",
        "gemini 500\n\n{\"error\":{\"message\":\"internal\",\"details\":" + Repeat(open16, 8192) +
            Repeat(close16, 8192) + "}}");
  Write(t, "regression_json_deep_message",
        "openai 200\n\n{\"choices\":[{\"message\":{\"content\":" + Repeat(open16, 8192) +
            Repeat(close16, 8192) + "}}]}");
  Write(t, "regression_json_deep_object",
        "anthropic 200\n\n" + Repeat("{\"a\":", 20000) + "1" + Repeat("}", 20000));
}

void VlmWireHelpers() {
  const std::string t = "vlm_wire_helpers";
  Write(t, "duration_48s", "D48s");
  Write(t, "duration_45_8s", "D45.8s");
  Write(t, "duration_tiny", "D0.000001s");
  Write(t, "duration_negative", "D-5s");
  Write(t, "regression_duration_1e300s", "D1e300s");
  Write(t, "headers_ms_and_s", "Hretry-after-ms: 1500\nretry-after: 2");
  Write(t, "headers_date", "Hretry-after: Wed, 21 Oct 2015 07:28:00 GMT");
  Write(t, "headers_far_date", "Hretry-after: Fri, 31 Dec 9999 23:59:59 GMT");
  Write(t, "regression_headers_ms_1e300", "Hretry-after-ms: 1e300");
  Write(t, "regression_headers_s_1e300", "Hretry-after: 1e300");
  Write(t, "redact_openai",
        "Rsk-test-0123456789abcdef\nIncorrect API key provided: sk-test-0123456789abcdef. "
        "Also sk-proj-AbC_12-**** and AIzaSyD-9tSrke72PouQMnMX-a7eZSW0jkFMBWY.");
  Write(t, "redact_near_miss", "R\nsk-abcde AIza123456789 sk-ant-api03-xyz");
  Write(t, "regression_redact_40k_sk", "R\nmessage: sk-" + Repeat("a", 40000));
  Write(t, "regression_redact_40k_aiza", "R\nAIza" + Repeat("0123456789", 4000));
  Write(t, "redact_key_repeated", "Rabcd1234\n" + Repeat("abcd1234 ", 2000));
  // Near misses: as long as the std::regex version survived (under ASan), so the fuzzer gets to
  // the crashing length by changing one count byte.
  Write(t, "redact_4k_sk", "R\nmessage: sk-" + Repeat("a", 4000));
  Write(t, "redact_4k_aiza", "Rkey\nAIza" + Repeat("Zz09", 1000));
  Write(t, "join_openai", "Jhttps://api.openai.com/\n/v1/chat/completions");
  Write(t, "join_local_v1", "Jhttp://localhost:11434/v1\n/v1/chat/completions");
  Write(t, "join_gemini",
        "Jhttps://generativelanguage.googleapis.com\n/v1beta/models/"
        "gemini-2.0-flash:generateContent");
}

void Answers() {
  const std::string t = "answer_parser";
  const char s1 = 0, s2 = 1, cot = 2, s1b = 3, s2b = 4;
  auto w = [&](const char* name, char style, const std::string& text) {
    Write(t, name, std::string(1, style) + text);
  };
  w("s1_bare", s1, "2");
  w("s1_image_1_better", s1, "Image 1 is better");
  w("s1_bold", s1, "**2**");
  w("s1_code_fence", s1, "```\n0\n```");
  w("s1_heading", s1, "# Verdict\n\n`2`");
  w("s1_ambiguous", s1, "Image 1 and Image 2 are both fine: 1 2");
  w("s1_decimal", s1, "0.5");
  w("s1_empty", s1, "  \n\t");
  w("s2_rationale", s2,
    "In Image 1 the arm is far from the cube; in Image 2 it grasps it.\n\nFinal answer: **2**");
  w("cot_answer", cot, "Based on the text above, the answer is 1.\r\nAnswer: 1");
  w("s1_2_yes", s1b, "Yes.");
  w("s2_2_no", s2b, "Answer: no");
  w("s2_2_digit", s2b, "1");
  w("long_rationale", s2, Repeat("Image 2 shows the block nearer the goal. ", 500) + "\n2");
  w("many_lines", s1, Repeat("1\n", 5000));
}

void Images() {
  const std::string t = "image";
  const cv::Mat rgb = Gradient(8, 6);
  auto header = [](uint8_t flags, unsigned w, unsigned h) {
    return std::string(1, static_cast<char>(flags)) + Le16(w) + Le16(h);
  };
  Write(t, "png_8x6", header(1, 0, 0) + Encoded(rgb, ImageEncoding::kPng));
  Write(t, "png_8x6_declared", header(1 | 4 | 8, 8, 6) + Encoded(rgb, ImageEncoding::kPng));
  Write(t, "jpeg_8x6", header(2 | 16, 0, 0) + Encoded(rgb, ImageEncoding::kJpeg));
  Write(
      t, "jpeg_16x16_progressive",
      header(2 | 32, 0, 0) + Imencode(Gradient(16, 16), ".jpg", {cv::IMWRITE_JPEG_PROGRESSIVE, 1}));
  cv::Mat gray(5, 7, CV_8UC1, cv::Scalar(90));
  Write(t, "png_gray_7x5", header(1, 0, 0) + Imencode(gray, ".png"));
  cv::Mat rgba(4, 4, CV_8UC4, cv::Scalar(10, 20, 30, 128));
  Write(t, "png_rgba_4x4", header(1 | 24, 0, 0) + Imencode(rgba, ".png"));
  cv::Mat deep(3, 5, CV_16UC3, cv::Scalar(1000, 30000, 65535));
  Write(t, "png_16bit_5x3", header(1, 0, 0) + Imencode(deep, ".png"));
  Write(t, "jpeg_gray_9x9",
        header(2, 0, 0) + Imencode(cv::Mat(9, 9, CV_8UC1, cv::Scalar(200)), ".jpg"));
  std::string raw(4 * 3 * 3, '\0');
  for (size_t i = 0; i < raw.size(); ++i) raw[i] = static_cast<char>(i * 7);
  Write(t, "raw_4x3", header(0, 4, 3) + raw);
  Write(t, "raw_fit", header(4 | 8, 3, 0) + std::string(3 * 3 * 5, '\x40'));
  // Refused from the header alone: a 100000 x 100000 PNG (IHDR CRC fixed up) and a JPEG
  // without its EOI marker.
  std::string bomb = Encoded(Gradient(2, 2), ImageEncoding::kPng);
  for (int i = 0; i < 2; ++i) {
    const uint32_t side = 100000;
    for (int b = 0; b < 4; ++b) bomb[16 + 4 * i + b] = static_cast<char>(side >> (24 - 8 * b));
  }
  const uint32_t crc =
      static_cast<uint32_t>(crc32(0, reinterpret_cast<const Bytef*>(bomb.data() + 12), 17));
  for (int b = 0; b < 4; ++b) bomb[29 + b] = static_cast<char>(crc >> (24 - 8 * b));
  Write(t, "png_bomb_header", header(1, 0, 0) + bomb);
  const std::string jpeg = Encoded(rgb, ImageEncoding::kJpeg);
  Write(t, "jpeg_truncated", header(2, 0, 0) + jpeg.substr(0, jpeg.size() / 2));
}

void ConfigTexts() {
  const std::string t = "config_text";
  using reward::ModelConfig;
  using reward::SessionSettings;
  Write(t, "model_default", "M" + ModelConfig{}.ToText());
  ModelConfig resnet;
  resnet.backbone = reward::Backbone::kResNet18;
  resnet.input_width = resnet.input_height = 64;
  resnet.ensemble_size = 5;
  resnet.learning_rate = 1e-3;
  resnet.seed = 42;
  Write(t, "model_resnet18", "M" + resnet.ToText());
  ModelConfig big_seed;
  big_seed.seed = uint64_t{1} << 63;  // the stoll parser refused it: restart exited 1
  Write(t, "regression_model_seed_2p63", "M" + big_seed.ToText());
  Write(t, "regression_model_width_wraps",
        "Mbackbone=cnn;input_width=4294967380;input_height=84;seed=18446744073709551615");
  Write(t, "model_odd", "Mbackbone=;learning_rate=inf;seed=-1;input_width=+84;;batch_size=0x20");
  SessionSettings settings;
  settings.goal = "move the red block onto the green target";
  settings.model.seed = 1234;
  Write(t, "session_default", "S" + settings.ToText());
  settings.model.seed = uint64_t{1} << 63;
  settings.replay_bytes = (uint64_t{1} << 53) + 1;  // a double would round it
  settings.rule.absolute_term = reward::AbsoluteTerm::kPotential;
  settings.rule.tau = 0.3f + 0.3f;
  Write(t, "regression_session_seed_2p63", "S" + settings.ToText());
  Write(t, "session_sparse", "Sgoal=reach\nk=16\nfrozen=1\nmodel=backbone=cnn\n\n");
  std::string bytes;
  for (int i = 0; i < 96; ++i) bytes += static_cast<char>(i * 37 + 11);
  Write(t, "struct_model", "m" + bytes);
  Write(t, "struct_session", "s" + bytes + bytes);
  Write(t, "struct_model_seed_max", "m" + std::string(40, '\xff'));
}

void Envelopes() {
  const std::string t = "checkpoint_envelope";
  const std::string payload = "PK\x03\x04 a LibTorch archive would be here";
  Write(t, "envelope_ok", std::string(1, '\0') + reward::WrapCheckpoint(payload));
  Write(t, "envelope_empty_payload", std::string(1, '\0') + reward::WrapCheckpoint(""));
  Write(t, "magic_only", std::string(1, '\0') + "AR3LCKP1");
  const std::string wrapped = reward::WrapCheckpoint(payload);
  Write(t, "truncated", std::string(1, '\0') + wrapped.substr(0, wrapped.size() - 1));
  Write(t, "size_huge", std::string("\x01\x01", 2) + std::string(8, '\xff') + payload);
  Write(t, "checksum_wrong", std::string("\x01\x02", 2) + std::string(8, '\x00') + payload);
  Write(t, "magic_wrong", std::string("\x01\x00", 2) + "AR3LCKP2" + payload);
}

void HttpHeads() {
  const std::string t = "http_request_head";
  Write(t, "prometheus",
        "PGET /metrics HTTP/1.1\r\nHost: 127.0.0.1:9090\r\nUser-Agent: Prometheus/2.45.0\r\n"
        "Accept: application/openmetrics-text;version=1.0.0,text/plain;version=0.0.4;q=0.5\r\n"
        "Accept-Encoding: gzip\r\nX-Prometheus-Scrape-Timeout-Seconds: 10");
  Write(t, "kubelet_probe",
        "PGET /healthz HTTP/1.1\nHost: 10.0.0.5:9090\nUser-Agent: kube-probe/1.29\nAccept: "
        "*/*\nConnection: close");
  Write(t, "http10", "PGET /healthz HTTP/1.0");
  Write(t, "absolute_form",
        "PHEAD http://localhost:9090/metrics?name[]=up HTTP/1.1\r\nHost: localhost:9090");
  Write(t, "asterisk", "POPTIONS * HTTP/1.1\r\nHost: x");
  Write(t, "bad_version", "PGET / HTTP/2.0\r\nHost: x");
  Write(t, "folding", "PGET / HTTP/1.1\r\nHost: x\r\n  folded");
  Write(t, "two_hosts", "PGET / HTTP/1.1\r\nHost: a\r\nhost: b");
  Write(t, "served_healthz", "SGET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
  Write(t, "served_metrics_head", "SHEAD /metrics HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
  Write(t, "served_post", "SPOST /metrics HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\n\r\nhello");
  Write(t, "served_unknown", "SGET /nope?x=1 HTTP/1.1\r\nHost: x\r\n\r\n");
  Write(t, "served_bad_line", "SGARBAGE\r\n");
  Write(t, "served_partial", "SGET /healthz HTTP/1.1\r\nHost: x\r\n");
  Write(t, "served_too_long",
        "SGET /metrics HTTP/1.1\r\nX-Long: " + Repeat("a", 9000) + "\r\n\r\n");
}

void HttpResponses() {
  const std::string t = "http_client_reply";
  auto response = [](const std::string& status, const std::string& headers,
                     const std::string& body) {
    return "HTTP/1.1 " + status + "\r\n" + headers +
           "Content-Length: " + std::to_string(body.size()) + "\r\n\r\n" + body;
  };
  Write(t, "openai_ok", response("200 OK", "Content-Type: application/json\r\n", kOpenAiOk));
  Write(t, "gemini_ok",
        response("200 OK", "Content-Type: application/json; charset=UTF-8\r\n", kGeminiOk));
  Write(
      t, "anthropic_ok",
      response("200 OK", "content-type: application/json\r\nrequest-id: req_1\r\n", kAnthropicOk));
  Write(
      t, "openai_429",
      response("429 Too Many Requests", "retry-after-ms: 1500\r\nRetry-After: 2\r\n", kOpenAi429));
  Write(t, "anthropic_529", response("529 Overloaded", "retry-after: 1e300\r\n", kAnthropic529));
  Write(t, "continue_then_ok", "HTTP/1.1 100 Continue\r\n\r\n" + response("200 OK", "", kGeminiOk));
  std::string chunked = "HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n";
  const std::string body = kOpenAiOk;
  chunked += "10\r\n" + body.substr(0, 16) + "\r\n";
  char size[16];
  std::snprintf(size, sizeof(size), "%zx", body.size() - 16);
  chunked += std::string(size) + "\r\n" + body.substr(16) + "\r\n0\r\n\r\n";
  Write(t, "chunked", chunked);
  Write(t, "gzip_ok", response("200 OK", "Content-Encoding: gzip\r\n", Gzip(kAnthropicOk)));
  Write(t, "no_length_close",
        std::string("HTTP/1.1 200 OK\r\nConnection: close\r\n\r\n") + kGeminiOk);
  // After another response on the same client, a folded first header line: libcurl 7.88
  // unfolded it into the previous response's freed header (heap use after free).
  Write(t, "regression_curl_folded_first_header",
        "\xFDHTTP/1.1 200 OK\r\n x: y\r\nContent-Length: 2\r\n\r\n{}");
  // Over the 4 KiB cap of the target: each must end RESOURCE_EXHAUSTED, never arrive.
  Write(t, "regression_cap_content_length",
        "HTTP/1.1 200 OK\r\nContent-Length: 100000\r\n\r\n" + Repeat("aaaaaaaaaa", 10000));
  Write(t, "regression_cap_chunked",
        "HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n" +
            Repeat("400\r\n" + std::string(1024, 'b') + "\r\n", 64) + "0\r\n\r\n");
  Write(t, "regression_cap_no_length",
        "HTTP/1.1 200 OK\r\nConnection: close\r\n\r\n" + Repeat("cccccccccc", 20000));
  Write(t, "regression_cap_gzip_bomb",
        response("200 OK", "Content-Encoding: gzip\r\nContent-Type: application/json\r\n",
                 Gzip(std::string(1 << 20, '['))));
}

// ---- request messages: method byte, varint length, bytes (see proto_requests_fuzzer.cc) ---

std::string Call(Method method, const google::protobuf::Message& request) {
  std::string out(1, static_cast<char>(method));
  uint64_t length = request.ByteSizeLong();
  do {
    out += static_cast<char>((length & 0x7f) | (length > 0x7f ? 0x80 : 0));
    length >>= 7;
  } while (length != 0);
  return out + request.SerializeAsString();
}

void SetImage(v1::Image* image, v1::Image::Encoding encoding, const std::string& data,
              uint32_t w = 0, uint32_t h = 0) {
  image->set_encoding(encoding);
  image->set_data(data);
  image->set_width(w);
  image->set_height(h);
}

void Requests() {
  const std::string t = "proto_requests";
  const std::string png = Encoded(Gradient(8, 6), ImageEncoding::kPng);
  const std::string jpeg = Encoded(Gradient(20, 10), ImageEncoding::kJpeg);
  const std::string raw(4 * 3 * 3, '\x55');

  v1::CreateSessionRequest create;
  create.set_session_id("ringworld-1");
  v1::SessionConfig* config = create.mutable_config();
  config->set_goal("move the red block onto the green target");
  config->set_alpha(0.5f);
  config->set_tau(0.52f);
  config->set_k(16);
  config->set_backbone("cnn");
  config->set_input_width(84);
  config->set_input_height(84);
  config->set_seed(7);
  config->set_query_image_encoding(v1::Image::PNG);
  Write(t, "create_session", Call(kCreateSession, create));
  config->set_seed(uint64_t{1} << 63);  // stored as text, must read back at restart
  config->set_replay_bytes((uint64_t{1} << 53) + 1);
  config->set_absolute_term(v1::SessionConfig::ABSOLUTE_TERM_POTENTIAL);
  config->set_potential_gamma(0.99f);
  config->set_learning_rate(1e-3);
  config->set_ensemble_size(5);
  Write(t, "regression_create_session_seed_2p63", Call(kCreateSession, create));
  config->set_backbone("resnet18");
  config->set_input_width(1u << 31);
  config->set_query_image_encoding(static_cast<v1::Image::Encoding>(7));
  Write(t, "create_session_bad", Call(kCreateSession, create));

  v1::ComputeRewardsRequest compute;
  compute.set_session_id("ringworld-1");
  compute.set_request_id(3);
  v1::Observation* obs = compute.add_observations();
  obs->set_env_id("env-0");
  obs->set_episode_id("ep-0");
  obs->set_step(0);
  SetImage(obs->mutable_frame(), v1::Image::RAW_RGB8, raw, 4, 3);
  obs->set_ground_truth(0.25);
  obs = compute.add_observations();
  obs->set_env_id("env-1");
  obs->set_episode_id("ep-7");
  obs->set_step(12);
  SetImage(obs->mutable_frame(), v1::Image::PNG, png);
  obs->set_env_reward(1.0);
  Write(t, "compute_rewards", Call(kComputeRewards, compute));
  obs = compute.add_observations();
  obs->set_env_id("");
  SetImage(obs->mutable_frame(), v1::Image::JPEG, jpeg, 20, 10);
  obs = compute.add_observations();
  obs->set_env_id("env-2");
  obs->set_ground_truth(std::numeric_limits<double>::quiet_NaN());
  obs = compute.add_observations();
  obs->set_env_id("env-3");
  SetImage(obs->mutable_frame(), v1::Image::RAW_RGB8, raw, 4, 4);
  Write(t, "stream_rewards_mixed", Call(kStreamRewards, compute));

  v1::RelabelRewardsRequest relabel;
  relabel.set_session_id("ringworld-1");
  relabel.set_min_model_version(2);
  relabel.set_request_id(1);
  *relabel.add_observations() = compute.observations(1);
  *relabel.add_observations() = compute.observations(2);
  Write(t, "relabel_rewards", Call(kRelabelRewards, relabel));

  v1::IngestLabelsRequest ingest;
  v1::LabelRecord* label = ingest.add_labels();
  label->set_query_id(42);
  label->set_label(1);
  label->set_source_backend("gemini");
  label->set_model("gemini-2.0-flash");
  label->set_prompt_style("S1");
  label->set_raw_answer("2");
  label = ingest.add_labels();
  label->set_label(0);
  v1::InlinePair* pair = label->mutable_inline_pair();
  pair->set_session_id("ringworld-1");
  SetImage(pair->mutable_first(), v1::Image::PNG, png);
  SetImage(pair->mutable_second(), v1::Image::JPEG, jpeg);
  pair->set_ground_truth_first(0.1);
  label = ingest.add_labels();
  label->set_query_id(43);  // no label: refused
  Write(t, "ingest_labels", Call(kIngestLabels, ingest));

  v1::Checkpoint checkpoint;
  checkpoint.set_session_id("ringworld-1");
  checkpoint.set_version(10);
  checkpoint.set_data(reward::WrapCheckpoint("PK\x03\x04 archive"));
  Write(t, "import_checkpoint", Call(kImportCheckpoint, checkpoint));

  v1::LabelPairRequest label_pair;
  label_pair.set_goal("move the red block onto the green target");
  SetImage(label_pair.mutable_first(), v1::Image::PNG, png);
  SetImage(label_pair.mutable_second(), v1::Image::RAW_RGB8, raw, 4, 3);
  label_pair.set_backend("scripted");
  label_pair.set_prompt_style("S2+CoT");
  label_pair.set_ground_truth_first(0.2);
  label_pair.set_ground_truth_second(0.8);
  Write(t, "label_pair", Call(kLabelPair, label_pair));

  v1::LeaseQueriesRequest lease;
  lease.set_max_queries(16);
  lease.set_lease_ms(60000);
  lease.set_labeler_id("labeler-0");
  v1::FailQueriesRequest fail;
  v1::QueryFailure* failure = fail.add_failures();
  failure->set_query_id(42);
  failure->set_reason("HTTP 429: quota");
  fail.set_release(true);
  v1::GetSessionRequest get;
  get.set_session_id("ringworld-1");
  v1::ListSessionsRequest list;
  list.set_page_size(10);
  list.set_page_token("a");
  v1::DeleteSessionRequest del;
  del.set_session_id("ringworld-1");
  v1::GetModelInfoRequest info;
  info.set_session_id("ringworld-1");
  v1::TrainRequest train;
  train.set_session_id("ringworld-1");
  train.set_updates(100);
  v1::ExportCheckpointRequest export_request;
  export_request.set_session_id("ringworld-1");
  export_request.set_version(3);
  v1::GetStatsRequest stats;
  v1::GetLabelerStatsRequest labeler_stats;
  Write(t, "other_rpcs",
        Call(kLeaseQueries, lease) + Call(kFailQueries, fail) + Call(kGetSession, get) +
            Call(kListSessions, list) + Call(kDeleteSession, del) + Call(kGetModelInfo, info) +
            Call(kTrain, train) + Call(kExportCheckpoint, export_request) + Call(kGetStats, stats) +
            Call(kGetLabelerStats, labeler_stats));
  Write(t, "not_parseable", std::string("\x04\x05\x0a\xff\xff\xff\x0f", 7));
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s CORPUS_DIR\n", argv[0]);
    return 2;
  }
  root = argv[1];
  ::mkdir(root.c_str(), 0755);
  VlmReplies();
  VlmWireHelpers();
  Answers();
  Images();
  ConfigTexts();
  Envelopes();
  HttpHeads();
  HttpResponses();
  Requests();
  return 0;
}
