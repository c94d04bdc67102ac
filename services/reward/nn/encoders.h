// Image encoders of the reward models (LibTorch). Input: [N, 3, H, W] float in [0, 1].
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/batchnorm.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/pimpl.h>

#include <memory>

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

 private:
  torch::nn::Conv2d conv1_{nullptr}, conv2_{nullptr}, conv3_{nullptr}, conv4_{nullptr};
  int64_t output_dim_;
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
