#include "services/reward/nn/encoders.h"

#include <ATen/Context.h>
#include <ATen/Functions.h>
#include <torch/nn/functional/activation.h>
#include <torch/nn/functional/pooling.h>
#include <torch/nn/modules/pooling.h>

namespace ar3l::reward::nn {
namespace F = torch::nn::functional;

namespace {

torch::nn::Conv2d Conv(int64_t in, int64_t out, int64_t kernel, int64_t stride, int64_t padding = 0,
                       bool bias = true) {
  return torch::nn::Conv2d(
      torch::nn::Conv2dOptions(in, out, kernel).stride(stride).padding(padding).bias(bias));
}

// BasicBlock: two 3x3 convs with batch norm and an identity (or 1x1 projection) shortcut.
class BasicBlockImpl : public torch::nn::Module {
 public:
  BasicBlockImpl(int64_t in, int64_t out, int64_t stride) {
    conv1_ = register_module("conv1", Conv(in, out, 3, stride, 1, false));
    bn1_ = register_module("bn1", torch::nn::BatchNorm2d(out));
    conv2_ = register_module("conv2", Conv(out, out, 3, 1, 1, false));
    bn2_ = register_module("bn2", torch::nn::BatchNorm2d(out));
    if (stride != 1 || in != out) {
      down_conv_ = register_module("down_conv", Conv(in, out, 1, stride, 0, false));
      down_bn_ = register_module("down_bn", torch::nn::BatchNorm2d(out));
    }
  }
  torch::Tensor forward(torch::Tensor x) {
    torch::Tensor y = F::relu(bn1_(conv1_(x)));
    y = bn2_(conv2_(y));
    torch::Tensor shortcut = down_conv_ ? down_bn_(down_conv_(x)) : x;
    return F::relu(y + shortcut);
  }

 private:
  torch::nn::Conv2d conv1_{nullptr}, conv2_{nullptr}, down_conv_{nullptr};
  torch::nn::BatchNorm2d bn1_{nullptr}, bn2_{nullptr}, down_bn_{nullptr};
};
TORCH_MODULE(BasicBlock);

}  // namespace

CnnEncoderImpl::CnnEncoderImpl(int input_width, int input_height) {
  conv1_ = register_module("conv1", Conv(3, 16, 5, 3));
  conv2_ = register_module("conv2", Conv(16, 32, 3, 2));
  conv3_ = register_module("conv3", Conv(32, 64, 3, 2));
  conv4_ = register_module("conv4", Conv(64, 128, 3, 2));
  output_dim_ = 128LL * CnnOutputSide(input_width) * CnnOutputSide(input_height);
}

torch::Tensor CnnEncoderImpl::forward(torch::Tensor images) {
  torch::Tensor x = F::relu(conv1_(images));
  x = F::relu(conv2_(x));
  x = F::relu(conv3_(x));
  x = F::relu(conv4_(x));
  return x.flatten(1);
}

ResNet18EncoderImpl::ResNet18EncoderImpl() {
  stem_conv_ = register_module("stem_conv", Conv(3, 64, 7, 2, 3, false));
  stem_bn_ = register_module("stem_bn", torch::nn::BatchNorm2d(64));
  torch::nn::Sequential layers;
  int64_t in = 64;
  for (int64_t out : {64, 128, 256, 512}) {
    const int64_t stride = out == 64 ? 1 : 2;
    layers->push_back(BasicBlock(in, out, stride));
    layers->push_back(BasicBlock(out, out, 1));
    in = out;
  }
  layers_ = register_module("layers", layers);
}

torch::Tensor ResNet18EncoderImpl::forward(torch::Tensor images) {
  torch::Tensor x = F::relu(stem_bn_(stem_conv_(images)));
  x = F::max_pool2d(x, F::MaxPool2dFuncOptions(3).stride(2).padding(1));
  x = layers_->forward(x);
  return x.mean({2, 3});  // global average pool -> [N, 512]
}

bool PackedCnnEncoder::Supported() { return at::hasMKLDNN(); }

PackedCnnEncoder::PackedCnnEncoder(const CnnEncoderImpl& encoder) {
  torch::NoGradGuard no_grad;
  for (const auto& conv : encoder.convs()) {
    const int64_t stride = conv->options.stride()->at(0);
    torch::Tensor weight = at::mkldnn_reorder_conv2d_weight(conv->weight.detach().to_mkldnn(),
                                                            /*padding=*/{0, 0}, {stride, stride},
                                                            /*dilation=*/{1, 1}, /*groups=*/1);
    layers_.push_back({std::move(weight), conv->bias.detach().to_mkldnn(), stride});
  }
}

torch::Tensor PackedCnnEncoder::ToPacked(const torch::Tensor& images) {
  return images.contiguous().to_mkldnn();
}

torch::Tensor PackedCnnEncoder::forward(const torch::Tensor& packed_images) const {
  torch::Tensor x = packed_images;
  for (const Layer& layer : layers_) {
    x = at::relu(at::mkldnn_convolution(x, layer.weight, layer.bias, /*padding=*/{0, 0},
                                        {layer.stride, layer.stride}, /*dilation=*/{1, 1},
                                        /*groups=*/1));
  }
  return x.to_dense().flatten(1);
}

std::shared_ptr<EncoderImpl> MakeEncoder(const ModelConfig& config) {
  if (config.backbone == Backbone::kResNet18) return std::make_shared<ResNet18EncoderImpl>();
  return std::make_shared<CnnEncoderImpl>(config.input_width, config.input_height);
}

}  // namespace ar3l::reward::nn
