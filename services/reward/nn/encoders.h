// Image encoders of the reward models (LibTorch). Input: [N, 3, H, W] float in [0, 1].
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/batchnorm.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/pimpl.h>

#include <memory>
#include <vector>

#include "services/reward/model_config.h"

namespace ar3l::reward::nn {

// Every encoder maps [N, 3, H, W] -> [N, output_dim()].
class EncoderImpl : public torch::nn::Module {
 public:
  virtual torch::Tensor forward(torch::Tensor images) = 0;
  virtual int64_t output_dim() const = 0;
};

// The paper's CNN: Conv(3->16,k5,s3) ReLU, Conv(16->32,k3,s2) ReLU, Conv(32->64,k3,s2) ReLU,
// Conv(64->128,k3,s2) ReLU, no padding, flatten. Flatten width follows the input size
// (512 at 84x84).
class CnnEncoderImpl : public EncoderImpl {
 public:
  CnnEncoderImpl(int input_width, int input_height);
  torch::Tensor forward(torch::Tensor images) override;  // [N,3,H,W] -> [N,128*h*w]
  int64_t output_dim() const override { return output_dim_; }
  std::vector<torch::nn::Conv2d> convs() const { return {conv1_, conv2_, conv3_, conv4_}; }

 private:
  torch::nn::Conv2d conv1_{nullptr}, conv2_{nullptr}, conv3_{nullptr}, conv4_{nullptr};
  int64_t output_dim_;
};

// Inference-only copy of a CnnEncoder with its weights pre-packed in oneDNN's blocked layout:
// activations stay blocked from layer to layer and no weight is reordered per call, which
// the eager path does for every conv (measured ~20-25% of a step at batch 16-64).
// With kBf16 the weights and the activations between layers are bfloat16 (biases stay fp32,
// oneDNN accumulates in fp32), the output is converted back to fp32.
class PackedCnnEncoder {
 public:
  static bool Supported();  // LibTorch built with oneDNN (MKL-DNN)
  // kBf16 also needs the CPU's AVX-512 BF16 instructions (without them oneDNN would emulate
  // bfloat16 at a fraction of the fp32 rate).
  static bool Supported(InferencePrecision precision);
  PackedCnnEncoder(const CnnEncoderImpl& encoder, InferencePrecision precision);
  // images: the oneDNN copy of [N,3,H,W] (ToPacked, same precision); returns dense fp32
  // [N, output_dim].
  torch::Tensor forward(const torch::Tensor& packed_images) const;
  static torch::Tensor ToPacked(const torch::Tensor& images, InferencePrecision precision);

 private:
  struct Layer {
    torch::Tensor weight, bias;  // oneDNN tensors
    int64_t stride;
  };
  std::vector<Layer> layers_;
};

// Inference-only copy of several CnnEncoders (of one input size) run as one network: the
// members' first convolutions as one conv with their output channels side by side, the later
// ones as grouped convs (group m = member m), so each oneDNN call reads the input once and has
// members x the channels to block over. Measured at b64 on one core, bf16: the 3-channel first
// layer alone took 0.61 ms (fp32 0.60), as one conv of 6 members 0.37 ms per member; the whole
// stack fused 1.0 ms per member, fp32 per member 2.0 ms.
class FusedCnnEncoders {
 public:
  FusedCnnEncoders(const std::vector<const CnnEncoderImpl*>& members, InferencePrecision precision);
  int members() const { return members_; }
  // packed_images: PackedCnnEncoder::ToPacked(images [N,3,H,W], precision); returns dense fp32
  // [N, members * 128, h, w], member m's channels at [m * 128, (m + 1) * 128).
  torch::Tensor forward(const torch::Tensor& packed_images) const;
  // Member m's encoder output [N, 128 * h * w] (its own flatten order) from forward's result.
  torch::Tensor MemberFeatures(const torch::Tensor& fused, int member) const;

 private:
  struct Layer {
    torch::Tensor weight, bias;  // oneDNN tensors: weight in `precision`, bias fp32
    int64_t stride, groups;
  };
  std::vector<Layer> layers_;
  int members_ = 0;
};

// ResNet-18 (BasicBlock x [2, 2, 2, 2]) with global average pooling: [N,3,H,W] -> [N,512].
// Random init: ImageNet weights cannot be fetched here; trained weights come from checkpoints.
class ResNet18EncoderImpl : public EncoderImpl {
 public:
  ResNet18EncoderImpl();
  torch::Tensor forward(torch::Tensor images) override;
  int64_t output_dim() const override { return 512; }

 private:
  torch::nn::Conv2d stem_conv_{nullptr};
  torch::nn::BatchNorm2d stem_bn_{nullptr};
  torch::nn::Sequential layers_{nullptr};
};

std::shared_ptr<EncoderImpl> MakeEncoder(const ModelConfig& config);

}  // namespace ar3l::reward::nn
